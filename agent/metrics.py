"""Tracking metrics exactly as the got10k toolkit's OTB experiment computes them.

Boxes are (x, y, w, h) with x, y the top-left corner, in pixels. Pure NumPy
functions, tested against hand-computed cases in tests/test_metrics.py.
"""

from __future__ import annotations

import numpy as np

IOU_THRESHOLDS = np.linspace(0, 1, 21)  # success curve: IoU strictly greater than each
CENTRE_THRESHOLDS = np.arange(0, 51)  # precision curve: centre error at most each, pixels
PRECISION_AT = 20


def rect_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of matching rows of two (N, 4) arrays of (x, y, w, h)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    left = np.maximum(a[:, 0], b[:, 0])
    top = np.maximum(a[:, 1], b[:, 1])
    right = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2])
    bottom = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.maximum(right - left, 0) * np.maximum(bottom - top, 0)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return np.clip(inter / np.maximum(union, np.finfo(float).eps), 0.0, 1.0)


def centre_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance between box centres, got10k's convention: centre = xy + (wh - 1) / 2."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ca = a[:, :2] + (a[:, 2:] - 1) / 2
    cb = b[:, :2] + (b[:, 2:] - 1) / 2
    return np.sqrt(((ca - cb) ** 2).sum(axis=1))


def valid_frames(gt: np.ndarray) -> np.ndarray:
    """Frames with ground truth: no NaN in the row (absent targets are left out)."""
    return ~np.isnan(np.asarray(gt, float)).any(axis=1)


def curves(boxes: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(success curve, precision curve, per-frame IoU) over the frames that have ground truth."""
    keep = valid_frames(gt)
    ious = rect_iou(boxes[keep], gt[keep])
    errors = centre_error(boxes[keep], gt[keep])
    success = (ious[:, None] > IOU_THRESHOLDS[None, :]).mean(axis=0)
    precision = (errors[:, None] <= CENTRE_THRESHOLDS[None, :]).mean(axis=0)
    return success, precision, ious


def summary(success: np.ndarray, precision: np.ndarray, ious: np.ndarray) -> dict[str, float]:
    return {
        "auc": float(np.mean(success)),
        "precision20": float(precision[PRECISION_AT]),
        "mean_iou": float(np.mean(ious)) if len(ious) else 0.0,
    }
