"""Small numeric helpers of the tracker: clamping, a parabola's vertex, integral-image corners."""

from __future__ import annotations

import numpy as np


def clamp(x, lo, hi):
    """x within [lo, hi] (np.clip of one number, without its overhead; NaN stays NaN)."""
    return lo if x < lo else hi if x > hi else x


def corner(a: np.ndarray, n: int) -> np.ndarray:
    """Coordinates rounded to integral-image indices 0 .. n."""
    return np.minimum(np.maximum(np.rint(a), 0), n).astype(np.intp)


def vertex(a: float, b: float, c: float) -> float:
    """Where the parabola through (-1, a), (0, b), (1, c) peaks, within +-0.5."""
    den = a - 2 * b + c
    return 0.0 if abs(den) < 1e-9 else clamp(float(0.5 * (a - c) / den), -0.5, 0.5)
