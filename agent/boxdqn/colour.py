"""The colour model's arithmetic: colour indices, box means over an integral image of target probability."""

from __future__ import annotations

import numpy as np

from skytrack.agent.boxdqn.features import GRID, PATCH
from skytrack.agent.boxdqn.numeric import corner

COLOUR_BITS = 3  # 8 levels per channel, 512 colours

_CELL_OFFSETS = (np.arange(GRID) - GRID / 2) * (
    PATCH / GRID
)  # each response cell's displacement, patch pixels


def colour_response(integral: np.ndarray, fx: float, fy: float, bw: float, bh: float) -> np.ndarray:
    """(GRID, GRID): the colour model's mean target probability in a box bw x bh (fractions of the window)
    centred on each cell of the filter's response map at size (fx, fy), laid out like that map."""
    u, v = _CELL_OFFSETS * fx + PATCH / 2, _CELL_OFFSETS * fy + PATCH / 2
    hw, hh = bw * PATCH / 2, bh * PATCH / 2
    # the boxes' columns depend on the cell's column only, their rows on its row: rows and columns broadcast
    u, v = u[None, :], v[:, None]
    return box_mean(integral, u - hw, v - hh, u + hw, v + hh).astype(np.float32)


def colour_index(patch: np.ndarray) -> np.ndarray:
    q = (patch >> (8 - COLOUR_BITS)).astype(np.int32)
    return (q[:, :, 0] << (2 * COLOUR_BITS)) | (q[:, :, 1] << COLOUR_BITS) | q[:, :, 2]


def box_mean(integral: np.ndarray, x0, y0, x1, y1) -> np.ndarray:
    n = integral.shape[0] - 1
    x0, x1, y0, y1 = corner(x0, n), corner(x1, n), corner(y0, n), corner(y1, n)
    total = integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
    area = np.maximum((x1 - x0) * (y1 - y0), 1)
    return total / area
