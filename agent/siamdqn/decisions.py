"""What the Q-network decides once per frame, and what each decision does to the box.

The Siamese cue proposes; the network chooses how far to believe it:

- follow: the best-scoring cell's box, its size blended in at SiamBAN's rate (what `dqn-peak` always does)
- hold-size: the best cell's centre, the present size kept (a scale jump the score does not justify)
- resize: the best cell's box whole (the target really changed size: zoom, turn, approach)
- second: the best cell at least two cells away from the first (a look-alike took the first place)
- keep: the box stays and the confidence is 0 (the target is occluded or gone: do not drift onto the
  background, look again from here)
- widen: search again in a view WIDE (1.6) times wider per side and follow its best cell (the target jumped
  outside the view: a fast target, a camera turn, a re-appearance)

With the box refiner (`dqn-refine`), a seventh: which cue to trust for the box's edges.

- refine: follow, and report the refiner's reading of the target's edges around follow's box (the tracker
  goes on from follow's box: fed back, the refiner shrinks the box onto a car's visible part under a crown)
"""

from __future__ import annotations

import numpy as np

ACTIONS = ("follow", "hold-size", "resize", "second", "keep", "widen")
FOLLOW, HOLD_SIZE, RESIZE, SECOND, KEEP, WIDEN = range(len(ACTIONS))
N_ACTIONS = len(ACTIONS)
HISTORY = 2  # the last decisions the state carries, one-hot
N_FEATURES = 16
STATE_SIZE = N_FEATURES + HISTORY * N_ACTIONS
# with the refiner: its decision, and what it would do (its reading's centre shift and log size change in
# units of follow's box, and how well it read the first frame's target, against the bar cf-dqn uses)
REFINE_ACTIONS = (*ACTIONS, "refine")
REFINE = len(ACTIONS)
N_REFINER_FEATURES = 5


def sizes(refine: bool) -> tuple[int, int]:
    """(decisions, state size) of the Q-network without or with the refiner's decision."""
    if not refine:
        return N_ACTIONS, STATE_SIZE
    n = len(REFINE_ACTIONS)
    return n, N_FEATURES + N_REFINER_FEATURES + HISTORY * n


EXPERT_MARGIN = 0.02  # another decision is the expert's only if it beats follow's overlap by this much


def second_best(pscore: np.ndarray, first: tuple[int, int], radius: int = 2) -> tuple[int, int]:
    """The best cell outside the (2 radius + 1)^2 square around `first`."""
    masked = pscore.copy()
    r, c = first
    masked[max(0, r - radius) : r + radius + 1, max(0, c - radius) : c + radius + 1] = -np.inf
    return np.unravel_index(int(np.argmax(masked)), masked.shape)


def expert(ious: np.ndarray, visible: bool) -> int:
    """The decision whose box overlaps the truth most; follow unless another gains EXPERT_MARGIN; keep
    while the target is not visible."""
    if not visible:
        return KEEP
    best = int(np.argmax(ious))
    return best if ious[best] >= ious[FOLLOW] + EXPERT_MARGIN else FOLLOW


def reward(ious: np.ndarray, action: int, visible: bool) -> float:
    """The seed's clipped reward: how much the decision's overlap beats follow's (x10), in [-1, 1]; while the
    target is not visible, +1 for keep and -1 for moving."""
    if not visible:
        return 1.0 if action == KEEP else -1.0
    return float(np.clip(10.0 * (ious[action] - ious[FOLLOW]), -1.0, 1.0))
