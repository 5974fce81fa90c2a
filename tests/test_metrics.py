"""got10k OTB metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from skytrack.agent import metrics


def test_iou_hand_computed():
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 4, 4]], float)
    b = np.array([[0, 0, 10, 10], [5, 0, 10, 10], [20, 20, 5, 5], [1, 1, 2, 2]], float)
    np.testing.assert_allclose(metrics.rect_iou(a, b), [1.0, 50 / 150, 0.0, 4 / 16])


def test_centre_error_uses_got10k_centres():
    a = np.array([[0, 0, 11, 11]], float)  # centre (5, 5)
    b = np.array([[3, 4, 11, 11]], float)  # centre (8, 9)
    assert metrics.centre_error(a, b)[0] == pytest.approx(5.0)


def test_ground_truth_tracker_scores_auc_20_of_21():
    gt = np.array([[10, 10, 20, 30], [12, 11, 20, 30], [14, 12, 21, 31]], float)
    success, precision, ious = metrics.curves(gt.copy(), gt)
    s = metrics.summary(success, precision, ious)
    assert s["auc"] == pytest.approx(20 / 21)  # IoU 1 is not strictly greater than the last threshold, 1
    assert s["precision20"] == 1.0 and s["mean_iou"] == 1.0


def test_nan_frames_are_left_out():
    gt = np.array([[0, 0, 10, 10], [np.nan] * 4, [0, 0, 10, 10]], float)
    boxes = np.array([[0, 0, 10, 10], [500, 500, 1, 1], [5, 0, 10, 10]], float)
    success, precision, ious = metrics.curves(boxes, gt)
    np.testing.assert_allclose(ious, [1.0, 1 / 3])
    # thresholds 0.00..0.30 (7 of 21) count both frames; 0.35..0.95 only the first
    expected = np.where(metrics.IOU_THRESHOLDS < 1 / 3, 1.0, 0.5)
    expected[-1] = 0.0
    np.testing.assert_allclose(success, expected)
    # centre error of frame 3 is 5 px: precision at 0..4 px is 1/2
    assert precision[4] == 0.5 and precision[5] == 1.0


def test_precision_curve_is_51_thresholds_and_success_21():
    assert len(metrics.CENTRE_THRESHOLDS) == 51 and metrics.CENTRE_THRESHOLDS[20] == 20
    assert len(metrics.IOU_THRESHOLDS) == 21
