"""A box's colour signature and how alike two are: the detector check's cue for telling one car from another
of another colour, where the detector sees only "a car".

The signature is a histogram of the box's inner part (INNER of its sides, about its centre, so that little
road or verge comes in): HUE_BINS bins of hue for coloured pixels (saturation and value at least
MIN_SATURATION and MIN_VALUE, OpenCV's 0-255 HSV), and three bins of brightness for the rest (grey, black and
white pixels have no hue worth the name). Two signatures are compared by their Bhattacharyya coefficient:
1 for the same colours, 0 for none in common.
"""

from __future__ import annotations

import cv2
import numpy as np

HUE_BINS = 12
GREY_BINS = 3
MIN_SATURATION = 60
MIN_VALUE = 40
INNER = 0.6
MIN_COLOURED = 0.5  # of a signature in hue bins, for it to be told apart by colour


def signature(image: np.ndarray, box) -> np.ndarray | None:
    """(HUE_BINS + GREY_BINS,) fractions summing to 1, of the BGR `image`'s pixels in the inner part of `box`
    (x, y, w, h); None where that part holds no pixel of the image."""
    x, y, w, h = (float(v) for v in box)
    if not all(np.isfinite((x, y, w, h))):
        return None
    cx, cy, hw, hh = x + w / 2, y + h / 2, INNER * w / 2, INNER * h / 2
    rows, cols = image.shape[:2]
    x0, x1 = max(0, int(cx - hw)), min(cols, int(np.ceil(cx + hw)))
    y0, y1 = max(0, int(cy - hh)), min(rows, int(np.ceil(cy + hh)))
    if x1 <= x0 or y1 <= y0:
        return None
    hsv = cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.int32)
    hue, saturation, value = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    coloured = (saturation >= MIN_SATURATION) & (value >= MIN_VALUE)
    grey = HUE_BINS + np.minimum(value * GREY_BINS // 256, GREY_BINS - 1)
    bins = np.where(coloured, hue * HUE_BINS // 180, grey)
    counts = np.bincount(bins, minlength=HUE_BINS + GREY_BINS).astype(np.float64)
    return counts / counts.sum()


def likeness(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """The Bhattacharyya coefficient of two signatures, 0 (no colour in common) to 1; 0 if either is None."""
    if a is None or b is None:
        return 0.0
    return float(np.sum(np.sqrt(a * b)))


def coloured(a: np.ndarray | None) -> bool:
    """At least MIN_COLOURED of signature `a` lies in hue bins (a red car, not a white, grey or black one)."""
    return a is not None and float(np.sum(a[:HUE_BINS])) >= MIN_COLOURED
