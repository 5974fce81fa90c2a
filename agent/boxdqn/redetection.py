"""Re-detection: once the target is lost, search windows at the last box, then on ever wider rings."""

from __future__ import annotations

import math

import numpy as np

from skytrack.agent.boxdqn.appearance import Appearance, colour_score
from skytrack.agent.boxdqn.features import square_side

LOST_PSR = 4.0  # below: no adaptation, and re-detection starts on the next frame
FOUND_PSR = 6.0  # re-detection accepts a peak this clear
LOST_PEAK = 0.35  # ... or a peak this much lower than its running mean while tracking: lost
FOUND_PEAK = 0.7  # re-detection accepts a peak this high against that mean
FOUND_COLOUR = 0.6  # ... whose box is this target-coloured against the running mean while tracking
PEAK_RATE = 0.1
SEARCH_RINGS = 3  # re-detection looks ever further around the last box, up to this many windows away
RING_FRAMES = 10  # ... one window further every this many lost frames (1/3 s at 30 Hz)


def redetect(
    app: Appearance,
    frame: np.ndarray,
    box: np.ndarray,
    lost_frames: int,
    mean_peak: float | None,
    mean_colour: float | None,
) -> np.ndarray | None:
    """The target's box if the filter finds it, with a clear peak, at the last box or, once it has been
    lost for RING_FRAMES (lost_frames counts this frame), in a window on a ring around it (the radius growing
    every RING_FRAMES lost frames); else None. An occluded target mostly reappears where it was hidden:
    searching further at
    once accepted look-alikes nearby while the target was still coming out from under a tree crown."""
    ring = min(SEARCH_RINGS, lost_frames // RING_FRAMES)
    step = square_side(box) * 0.6 * ring
    best, best_score = None, -np.inf
    for k in range(1 if ring == 0 else 9):
        dx, dy = (
            (0.0, 0.0) if k == 0 else (math.cos(k * math.pi / 4) * step, math.sin(k * math.pi / 4) * step)
        )
        probe = box + np.array([dx, dy, 0.0, 0.0])
        c = app.cues(frame, probe, sizes=1)
        if c.psr < FOUND_PSR or (mean_peak and c.norm < FOUND_PEAK * mean_peak):
            continue
        if mean_colour and colour_score(c, c.peak) < FOUND_COLOUR * mean_colour:
            continue  # the filter's shape, but not the target's colours
        if c.norm > best_score:
            best, best_score = c, c.norm
    return None if best is None else best.peak
