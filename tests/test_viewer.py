"""The viewer's overlay: the agent's box only while its track is fresh, and the agent's state."""

from __future__ import annotations

import numpy as np

from skytrack.ground import wire
from skytrack.viewer import TRACK_COLOUR, TRACK_MAX_AGE_S, annotate


def _header(time_us: int) -> wire.FrameHeader:
    nan = float("nan")
    return wire.FrameHeader(
        1,
        time_us,
        0,
        320,
        240,
        wire.Encoding.BGR8,
        200.0,
        200.0,
        160.0,
        120.0,
        (nan,) * 3,
        (1.0, 0, 0, 0),
        nan,
        nan,
    )


def _box_drawn(image: np.ndarray) -> bool:
    """The track's colour on the box's left edge (x = 100, rows 80..120)."""
    return bool((image[80:120, 100] == TRACK_COLOUR).all(axis=1).any())


def test_the_agents_box_is_drawn_while_fresh_and_dropped_once_stale():
    image = np.zeros((240, 320, 3), np.uint8)
    track = {
        "seq": 1,
        "time_us": 10_000_000,
        "box": [100, 80, 40, 40],
        "confidence": 1.0,
        "action": "tracking",
    }
    assert _box_drawn(annotate(image, _header(10_000_000), None, track))
    assert _box_drawn(annotate(image, _header(10_000_000 + int(0.5 * TRACK_MAX_AGE_S * 1e6)), None, track))
    # the agent stopped publishing (tracking ended, or it died): its last box is not left on the road
    assert not _box_drawn(annotate(image, _header(10_000_000 + int(2 * TRACK_MAX_AGE_S * 1e6)), None, track))
    assert not _box_drawn(annotate(image, _header(10_000_000), None, None))


def test_the_agents_state_is_shown():
    image = np.zeros((240, 320, 3), np.uint8)
    track = {"seq": 1, "time_us": 0, "box": None, "confidence": 0.0, "action": "lost"}
    silent = annotate(image, _header(0), None, None)
    lost = annotate(image, _header(0), None, track)
    assert (silent[:20] != 0).any() and (lost[:20] != 0).any()  # a line of text in the corner
    assert not np.array_equal(silent[:20], lost[:20])  # and it says different things
