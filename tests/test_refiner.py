"""The box refiner: its NumPy inference, its codes, its first-frame check, training, and what it does for the
tracker."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from skytrack.agent.boxdqn import refiner
from skytrack.agent.evaluation import run_sequence
from skytrack.agent.metrics import rect_iou
from skytrack.agent.trackers import make_tracker
from skytrack.training.refiner import train
from skytrack.training.tracker import SequenceMaker


def _iou(a, b) -> float:
    return float(rect_iou(np.array([a], float), np.array([b], float))[0])


def test_numpy_inference_matches_the_torch_network():
    torch.manual_seed(0)
    net = refiner.build_network().eval()
    for m in net:
        if isinstance(m, torch.nn.BatchNorm2d):  # batch norm that is not the identity: folding must be right
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
    crops = np.random.default_rng(0).integers(0, 256, (4, refiner.INPUT, refiner.INPUT, 3), dtype=np.uint8)
    with torch.no_grad():
        expected = net(refiner.to_tensor(torch.from_numpy(crops))).numpy()
    ours = refiner.NumpyRefiner(refiner.export(net))
    assert np.allclose([ours(c) for c in crops], expected, atol=1e-5)
    assert ours.check_iou == refiner.CHECK_IOU  # weights without a calibration of their own


def test_codes_are_in_units_of_the_box_and_decode_inverts_encode():
    box, target = np.array([10.0, 20.0, 40.0, 20.0]), np.array([14.0, 18.0, 60.0, 10.0])
    code = refiner.encode(box, target)
    assert code[0] == pytest.approx((44 - 30) / 40) and code[2] == pytest.approx(np.log(1.5))
    assert np.allclose(refiner.decode(box, code), target, atol=1e-4)


def test_missing_weights_say_how_to_make_them(tmp_path):
    with pytest.raises(FileNotFoundError, match="train-refiner"):
        refiner.load(tmp_path / "none.npz")


def test_shipped_refiner_reads_simulator_targets_but_not_a_featureless_patch():
    net = refiner.load()
    assert 0.5 < net.check_iou < 1.0
    seq = SequenceMaker(7).sequence(1)
    iou, _ = refiner.check(net, seq.images[0], seq.groundtruth[0])
    assert iou >= net.check_iou, iou  # a rendered car or pedestrian: its edges are found again
    noise = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    iou, _ = refiner.check(net, noise, np.array([300.0, 200.0, 40.0, 30.0]))
    assert iou < net.check_iou, iou  # nothing there to read: the tracker does without it


def test_tracker_reports_the_refiners_box_and_goes_on_from_its_own():
    """Rendered sequences as `make-sequences` writes them (loose boxes): the refiner is used and the boxes
    reported overlap the truth more than without it, while the tracker's own box, which it searches and learns
    from, is the same box as without the refiner."""
    maker = SequenceMaker(11)
    with_refiner, without = [], []
    for seq in (maker.sequence(30), maker.sequence(30)):
        tracker, plain = make_tracker("cf-dqn"), make_tracker("cf-dqn-norefine")
        with_refiner.append(run_sequence(tracker, seq).success.mean())
        without.append(run_sequence(plain, seq).success.mean())
        assert tracker.refining and not plain.refining
        assert np.array_equal(tracker.box, plain.box)
    assert np.mean(with_refiner) > np.mean(without), (with_refiner, without)


def test_training_smoke_and_determinism(tmp_path):
    tiny = dict(
        sequences=2,
        test_sequences=1,
        frames=4,
        epochs=1,
        jobs=1,
        calibration_frames=3,
        threads=1,
        progress=lambda _: None,
    )
    a = train(out=tmp_path / "a" / "refiner.npz", **tiny)
    train(out=tmp_path / "b" / "refiner.npz", **tiny)
    with np.load(tmp_path / "a" / "refiner.npz") as za, np.load(tmp_path / "b" / "refiner.npz") as zb:
        assert za.files == zb.files and all(np.array_equal(za[k], zb[k]) for k in za.files)
        assert "check_iou" in za.files
    report = json.loads((tmp_path / "a" / "refiner.json").read_text())
    assert report["training_crops"] == a["training_crops"] > 0
    assert 0 < report["held_out"]["iou_before"] < 1 and 0 <= report["calibration"]["check_iou"] <= 1
    net = refiner.load(tmp_path / "a" / "refiner.npz")
    assert net(np.zeros((refiner.INPUT, refiner.INPUT, 3), np.uint8)).shape == (4,)
