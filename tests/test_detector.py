"""The acquisition detector: decoding, the shipped weights on held-out simulator scenes, training, ONNX."""

from __future__ import annotations

import numpy as np
import pytest

from skytrack.agent.detector import (
    CLASSES,
    INPUT_H,
    INPUT_W,
    STRIDE,
    WEIGHTS,
    Detection,
    DetectorError,
    OnnxDetector,
    SimDetector,
    decode,
    export_onnx,
    nearest,
)
from skytrack.training.detector import SceneMaker, evaluate, random_lighting, targets_for, train


def test_decode_reads_peaks_sizes_and_offsets():
    gh, gw = INPUT_H // STRIDE, INPUT_W // STRIDE
    heat = np.zeros((len(CLASSES), gh, gw), np.float32)
    size = np.zeros((2, gh, gw), np.float32)
    offset = np.zeros((2, gh, gw), np.float32)  # raw: sigmoid(0) = half a cell
    heat[0, 10, 20] = 0.9
    heat[0, 10, 21] = 0.5  # not a local maximum
    size[:, 10, 20] = (np.log(5.0), np.log(2.0))  # 5 x 2 cells
    heat[1, 40, 60] = 0.2  # below the threshold
    (d,) = decode(heat, size, offset, sx=2.0, sy=2.0, threshold=0.35)
    assert d.kind == "car" and d.score == pytest.approx(0.9)
    cx, cy = (20.5 * STRIDE * 2, 10.5 * STRIDE * 2)
    assert d.centre == pytest.approx((cx, cy))
    assert d.box[2:] == pytest.approx((5 * STRIDE * 2, 2 * STRIDE * 2), rel=1e-5)


def test_nearest_picks_by_class_and_distance():
    a = Detection((0, 0, 10, 10), "car", 0.9)
    b = Detection((100, 100, 10, 10), "pedestrian", 0.8)
    assert nearest([a, b], (90, 90)) is b
    assert nearest([a, b], (90, 90), kind="car") is a
    assert nearest([a, b], (90, 90), kind="car", max_distance=20) is None


def test_training_targets_mark_each_object_once():
    scene = SceneMaker(3).scene()
    while not scene.boxes:
        scene = SceneMaker(4).scene()
    heat, size, offset, mask = targets_for(scene, flip=False)
    assert mask.sum() <= len(scene.boxes) and heat.max() == pytest.approx(1.0)
    assert (offset >= 0).all() and (offset <= 1).all()


def test_varied_light_changes_the_light_not_the_scene():
    plain, varied = SceneMaker(7).scene(), SceneMaker(7, varied_light=True).scene()
    assert plain.boxes == varied.boxes and plain.kinds == varied.kinds
    assert not np.array_equal(plain.image, varied.image)
    lights = [random_lighting(np.random.default_rng(s)) for s in range(40)]
    assert min(li.time_of_day_h for li in lights) < 9 and max(li.time_of_day_h for li in lights) > 17
    assert 0 < sum(li.haze_visibility_m > 0 for li in lights) < 40


def test_shipped_weights_find_cars_and_pedestrians_in_unseen_scenes():
    det = SimDetector(WEIGHTS, threshold=0.05)
    maker = SceneMaker(987_654, varied_light=True)  # seeds the training never saw, lit as training lights
    report = evaluate(det.detect, [maker.scene() for _ in range(60)])
    print(report)
    assert report["car"]["objects"] > 40
    # shipped: AP50 0.58 for cars, 0.48 for pedestrians on the 200 held-out scenes of `skytrack eval detector`
    assert report["car"]["ap50"] > 0.4 and report["car"]["recall"] > 0.45
    assert report["pedestrian"]["ap50"] > 0.15


def test_training_smoke_writes_loadable_weights(tmp_path):
    report = train(
        images=24, epochs=1, eval_images=4, out=tmp_path / "det.pt", batch=8, progress=lambda _: None
    )
    assert (tmp_path / "det.pt").is_file() and (tmp_path / "det.json").is_file()
    assert set(report["held_out"]) == set(CLASSES)
    SimDetector(tmp_path / "det.pt").detect(np.zeros((480, 640, 3), np.uint8))


def test_onnx_detector_reads_the_yolov8_layout_the_project_exports(tmp_path):
    pytest.importorskip("onnx")
    path = export_onnx(WEIGHTS, tmp_path / "detector.onnx")
    onnx_det = OnnxDetector(
        path, classes={0: "car", 1: "pedestrian"}, input_size=(INPUT_W, INPUT_H), threshold=0.05
    )
    sim_det = SimDetector(WEIGHTS, threshold=0.05)
    maker = SceneMaker(55)
    scenes = [maker.scene() for _ in range(30)]
    a, b = evaluate(sim_det.detect, scenes), evaluate(onnx_det.detect, scenes)
    print(a, b)
    assert b["car"]["ap50"] > 0.8 * a["car"]["ap50"] > 0


def test_bad_detector_files_fail_clearly(tmp_path):
    with pytest.raises(DetectorError, match="no such ONNX file"):
        OnnxDetector(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\0" * 64)
    with pytest.raises(DetectorError, match="cannot load"):
        OnnxDetector(junk)
    with pytest.raises(DetectorError, match="no detector weights"):
        SimDetector(tmp_path / "none.pt")
