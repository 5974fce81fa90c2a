"""ADNet's box actions: move a little or twice as far, grow, shrink, stop; and the expert that labels them."""

from __future__ import annotations

import numpy as np

from skytrack.agent.metrics import rect_iou

ACTIONS = ("left", "right", "up", "down", "left2", "right2", "up2", "down2", "bigger", "smaller", "stop")
N_ACTIONS = len(ACTIONS)
STOP = ACTIONS.index("stop")
MOVE = 0.05  # a single move, as a fraction of the box's width or height; double moves are twice as far
SCALE = 1.05
MAX_STEPS = 6
HISTORY = 3  # past actions in the state, one-hot


def _action_table() -> np.ndarray:
    """Per action: (dx / w, dy / h, scale factor)."""
    table = np.zeros((N_ACTIONS, 3))
    table[:, 2] = 1.0
    for a, name in enumerate(ACTIONS):
        step = MOVE * (2 if name.endswith("2") else 1)
        base = name.rstrip("2")
        table[a, 0] = {"left": -step, "right": step}.get(base, 0.0)
        table[a, 1] = {"up": -step, "down": step}.get(base, 0.0)
        table[a, 2] = {"bigger": SCALE, "smaller": 1 / SCALE}.get(name, 1.0)
    return table


ACTION_TABLE = _action_table()


def _moved(box: np.ndarray, dx, dy, f) -> np.ndarray:
    """The box (x, y, w, h) moved by (dx w, dy h) and scaled by f about its centre; dx, dy, f scalars or
    arrays."""
    x, y, w, h = box
    return np.stack(
        np.broadcast_arrays(x + dx * w + (1 - f) * w / 2, y + dy * h + (1 - f) * h / 2, w * f, h * f), axis=-1
    )


def apply_actions(box: np.ndarray) -> np.ndarray:
    """(N_ACTIONS, 4): the box (x, y, w, h) after each action; scaling keeps the centre."""
    return _moved(box, *ACTION_TABLE.T)


def apply_action(box: np.ndarray, action: int) -> np.ndarray:
    """The box (x, y, w, h) after one action."""
    return _moved(box, *ACTION_TABLE[action])


EXPERT_MARGIN = 0.02


def expert_action(box: np.ndarray, gt: np.ndarray) -> int:
    """The action whose box overlaps `gt` most; stop unless one raises the overlap by EXPERT_MARGIN
    (smaller gains are within the ground truth's own noise, and would teach restlessness)."""
    ious = rect_iou(apply_actions(box), np.tile(gt, (N_ACTIONS, 1)))
    ious[STOP] += EXPERT_MARGIN
    return int(ious.argmax())
