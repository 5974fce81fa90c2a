"""Benchmark layouts on tiny generated fixtures, bad input, and the `skytrack eval tracker` command."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from skytrack.agent.datasets import DatasetError, load_sequences
from skytrack.cli import app


def _frames(folder, n=12, size=(160, 120), names="{:04d}.jpg", moving=True):
    folder.mkdir(parents=True, exist_ok=True)
    boxes = []
    rng = np.random.default_rng(0)
    bg = rng.integers(60, 120, (size[1], size[0], 3), dtype=np.uint8)
    for i in range(n):
        img = bg.copy()
        x, y = 30 + (3 * i if moving else 0), 40 + i
        cv2.rectangle(img, (x, y), (x + 24, y + 18), (20, 20, 230), -1)
        cv2.imwrite(str(folder / names.format(i + 1)), img)
        boxes.append((x, y, 25, 19))
    return boxes


def _write_gt(path, boxes, sep=","):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(sep.join(str(v) for v in b) for b in boxes) + "\n")


def test_otb_layout(tmp_path):
    boxes = _frames(tmp_path / "SeqA" / "img")
    _write_gt(tmp_path / "SeqA" / "groundtruth_rect.txt", boxes, sep="\t")
    (seq,) = load_sequences(tmp_path)
    assert seq.name == "SeqA" and len(seq.frames) == 12 and seq.groundtruth.shape == (12, 4)


def test_uav123_layout(tmp_path):
    boxes = _frames(tmp_path / "data_seq" / "UAV123" / "car1", names="{:06d}.jpg")
    boxes[3] = ("NaN",) * 4
    _write_gt(tmp_path / "anno" / "UAV123" / "car1.txt", boxes)
    (seq,) = load_sequences(tmp_path)
    assert seq.name == "car1" and np.isnan(seq.groundtruth[3]).all()


def test_visdrone_layout(tmp_path):
    boxes = _frames(tmp_path / "sequences" / "uav0000001", names="img{:07d}.jpg")
    _write_gt(tmp_path / "annotations" / "uav0000001.txt", boxes)
    (seq,) = load_sequences(tmp_path)
    assert seq.name == "uav0000001" and len(seq.frames) == 12


@pytest.mark.parametrize(
    "damage, message",
    [
        (
            lambda d: (d / "SeqA" / "groundtruth_rect.txt").write_text("1,2,3,4\n1,2,x,4\n"),
            "groundtruth_rect.txt:2: expected 4 numbers",
        ),
        (
            lambda d: (d / "SeqA" / "groundtruth_rect.txt").write_text("1,2,3\n"),
            "groundtruth_rect.txt:1: expected 4 numbers",
        ),
        (
            lambda d: (d / "SeqA" / "groundtruth_rect.txt").write_text("1,2,3,4\n" * 5),
            "5 ground-truth lines for 12 images",
        ),
        (
            lambda d: [p.unlink() for p in sorted((d / "SeqA" / "img").iterdir())[6:]],
            "12 ground-truth lines but only 6 images",
        ),
        (
            lambda d: cv2.imwrite(str(d / "SeqA" / "img" / "0005.jpg"), np.zeros((50, 50, 3), np.uint8)),
            "0005.jpg: image is 50x50",
        ),
        (
            lambda d: (d / "SeqA" / "groundtruth_rect.txt").write_text(
                "NaN,NaN,NaN,NaN\n" + "1,2,3,4\n" * 11
            ),
            ":1: the first frame needs a box",
        ),
        (lambda d: [p.unlink() for p in (d / "SeqA" / "img").iterdir()], "no images"),
    ],
)
def test_bad_input_names_file_and_line(tmp_path, damage, message):
    boxes = _frames(tmp_path / "SeqA" / "img")
    _write_gt(tmp_path / "SeqA" / "groundtruth_rect.txt", boxes)
    damage(tmp_path)
    with pytest.raises(DatasetError, match=message.replace(".", r"\.")):
        load_sequences(tmp_path)


def test_not_a_benchmark_folder(tmp_path):
    with pytest.raises(DatasetError, match="not an OTB, UAV123 or VisDrone-SOT layout"):
        load_sequences(tmp_path)


def test_eval_command_json_plots_and_progress(tmp_path):
    boxes = _frames(tmp_path / "data" / "SeqA" / "img", n=20)
    _write_gt(tmp_path / "data" / "SeqA" / "groundtruth_rect.txt", boxes)
    boxes = _frames(tmp_path / "data" / "SeqB" / "img", n=15, moving=False)
    boxes[10:12] = [("NaN",) * 4] * 2  # the target absent (UAV123 marks it so)
    _write_gt(tmp_path / "data" / "SeqB" / "groundtruth_rect.txt", boxes)
    out = tmp_path / "r.json"
    result = CliRunner().invoke(
        app,
        [
            "eval",
            "tracker",
            "--data",
            str(tmp_path / "data"),
            "--tracker",
            "csrt",
            "--tracker",
            "kcf",
            "--json",
            str(out),
            "--plots",
            str(tmp_path / "plots"),
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    for name in ("csrt", "kcf"):
        r = report["trackers"][name]
        assert {"auc", "precision20", "mean_iou", "fps"} <= set(r)
        assert set(r["sequences"]) == {"SeqA", "SeqB"}
        assert {"auc", "precision20", "mean_iou", "fps"} <= set(r["sequences"]["SeqA"])
    assert report["trackers"]["csrt"]["auc"] > 0.6  # an easy synthetic target
    assert (tmp_path / "plots" / "success_plot.png").stat().st_size > 1000
    assert (tmp_path / "plots" / "precision_plot.png").stat().st_size > 1000
    gone = report["trackers"]["csrt"]["with_absent_frames"]
    assert gone["sequences"] == ["SeqB"] and gone["absent_frames"] == 2
    assert 0 <= gone["confidence_absent"] <= 1
    tables = (tmp_path / "plots" / "results.md").read_text()
    assert "| csrt |" in tables and "| SeqB |" in tables and "confidence while absent" in tables


def test_eval_refuses_unknown_tracker_and_missing_nanotrack(tmp_path):
    boxes = _frames(tmp_path / "SeqA" / "img")
    _write_gt(tmp_path / "SeqA" / "groundtruth_rect.txt", boxes)
    r = CliRunner().invoke(app, ["eval", "tracker", "--data", str(tmp_path), "--tracker", "bogus"])
    assert r.exit_code == 2 and "unknown tracker 'bogus'" in r.output
    empty = tmp_path / "no-models"
    empty.mkdir()
    args = [
        "eval",
        "tracker",
        "--data",
        str(tmp_path),
        "--tracker",
        "nanotrack",
        "--nanotrack-dir",
        str(empty),
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2 and "--nanotrack-dir" in r.output and "no-models" in r.output
