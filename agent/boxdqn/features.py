"""The search window and what the tracker sees in it: the window crop and its cell features
(gradient orientation, brightness, colour opponents)."""

from __future__ import annotations

import math

import cv2
import numpy as np

GRID = 32  # filter cells per side of the search window
CELL = 4
PATCH = GRID * CELL
SEARCH = 2.0  # search window side at the first frame, in units of the context-padded box (SiamFC's
#               sqrt((w+p)(h+p)), p = (w+h)/2); afterwards its width and height follow the box's
BINS = 9


def _hann(n: int) -> np.ndarray:
    h = np.hanning(n + 2)[1:-1]
    return np.outer(h, h).astype(np.float32)


HANN = _hann(GRID)
_SLOTS = (
    2 * BINS + 2
)  # per cell: orientations 0 .. 2 pi in BINS / pi steps, and the upper neighbour of the last


def _cell_index(ph: int, pw: int, cell: int) -> np.ndarray:
    """Per pixel of a ph x pw image, _SLOTS times the index of its cell (row-major)."""
    rows, cols = np.arange(ph) // cell, np.arange(pw) // cell
    return ((rows[:, None] * (pw // cell) + cols[None, :]) * _SLOTS).ravel().astype(np.intp)


_CELL_INDEX: dict[tuple[int, int, int], np.ndarray] = {}
_LAB_SCALE = np.array([1 / 100, 2 / 255, 2 / 255], np.float32)  # float Lab to the units of 8-bit Lab / 255,
#                                                                 times the opponent channels' weight 2


def cell_features(image: np.ndarray, cell: int = CELL) -> np.ndarray:
    """(H, W, 3) BGR uint8, H and W multiples of `cell` -> (H / cell, W / cell, BINS + 3) float32 cells:
    gradient orientation (unsigned, soft-binned, contrast-normalised per cell), brightness and two
    colour-opponent channels (Lab, relative to the image's mean)."""
    ph, pw = image.shape[:2]
    gh, gw = ph // cell, pw // cell
    key = (ph, pw, cell)
    if key not in _CELL_INDEX:
        _CELL_INDEX[key] = _cell_index(ph, pw, cell)
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    unit = 1 / (255 * cell * cell)  # grey levels in 0 .. 1; cells hold the mean over their pixels
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=1, scale=unit)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=1, scale=unit)
    mag, ang = cv2.cartToPolar(gx, gy)
    mag, pos = mag.ravel(), ang.ravel()
    pos *= np.float32(BINS / math.pi)  # 0 .. 2 BINS: the bins' slots; unsigned orientation folds them below
    frac, whole = np.modf(pos)
    slot = _CELL_INDEX[key] + whole.astype(np.intp)
    upper = mag * frac  # soft binning: this much to the next slot up, the rest to the slot
    n = gh * gw * _SLOTS
    slots = np.bincount(slot, mag - upper, n)
    slots[1:] += np.bincount(slot, upper, n)[:-1]
    slots = slots.reshape(gh, gw, _SLOTS)
    cells = (slots[:, :, :BINS] + slots[:, :, BINS : 2 * BINS]).astype(np.float32)
    cells[:, :, :2] += slots[:, :, 2 * BINS :]  # orientation 2 pi (and its upper neighbour) is 0
    cells /= np.sqrt((cells * cells).sum(axis=2, keepdims=True)) + 0.02
    cells *= 0.5
    small = cv2.resize(image, (gw, gh), interpolation=cv2.INTER_AREA).astype(np.float32) * (1 / 255)
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2Lab)
    lab -= np.array(cv2.mean(lab)[:3], np.float32)
    lab *= _LAB_SCALE
    return np.concatenate([cells, lab], axis=2)


def features(patch: np.ndarray) -> np.ndarray:
    """(PATCH, PATCH, 3) BGR uint8 -> (GRID, GRID, BINS + 3) cell features (cell_features), Hann-windowed."""
    return cell_features(patch) * HANN[:, :, None]


def square_side(box: np.ndarray) -> float:
    w, h = box[2], box[3]
    p = (w + h) / 2
    return math.sqrt((w + p) * (h + p)) * SEARCH


def crop(
    frame: np.ndarray, cx: float, cy: float, side_x: float, side_y: float, size: int | tuple[int, int] = PATCH
) -> np.ndarray:
    """The window side_x x side_y pixels centred on (cx, cy), resized to size x size (or size = (width,
    height)); edges replicated. A window more than twice the output is first shrunk by an integer factor
    (area filter), its region only."""
    out_w, out_h = (size, size) if isinstance(size, int) else size
    s_x, s_y = out_w / side_x, out_h / side_y
    k = int(1 / max(s_x, s_y)) if max(s_x, s_y) < 0.5 else 1
    ox = oy = 0.0
    if k > 1:
        h, w = frame.shape[:2]
        x0 = max(0, int(math.floor(cx - side_x / 2)) - k)
        y0 = max(0, int(math.floor(cy - side_y / 2)) - k)
        x1 = min(w, int(math.ceil(cx + side_x / 2)) + k)
        y1 = min(h, int(math.ceil(cy + side_y / 2)) + k)
        x1, y1 = x0 + (x1 - x0) // k * k, y0 + (y1 - y0) // k * k
        if x1 > x0 and y1 > y0:
            frame = cv2.resize(
                frame[y0:y1, x0:x1], ((x1 - x0) // k, (y1 - y0) // k), interpolation=cv2.INTER_AREA
            )
            ox, oy = x0 + (k - 1) / 2, y0 + (k - 1) / 2  # small pixel i is centred on frame pixel ox + k i
        else:
            k = 1
    m = np.array(
        [[s_x * k, 0, s_x * (ox - cx) + out_w / 2], [0, s_y * k, s_y * (oy - cy) + out_h / 2]], np.float32
    )
    return cv2.warpAffine(frame, m, (out_w, out_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
