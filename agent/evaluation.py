"""One-pass evaluation of trackers on benchmark sequences (got10k's OTB rules).

Frame 1 initialises the tracker with the ground truth and counts as a result
(IoU 1); every later frame is one `update`. FPS counts `update` time only.
Curves are averaged over sequences; AUC is the mean of the success curve.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skytrack.agent import metrics
from skytrack.agent.datasets import Sequence
from skytrack.agent.interfaces import Tracker


@dataclass
class SequenceResult:
    name: str
    boxes: np.ndarray
    update_s: float
    frames: int
    success: np.ndarray = field(default_factory=lambda: np.zeros(0))
    precision: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ious: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def fps(self) -> float:
        return (self.frames - 1) / self.update_s if self.update_s > 0 else float("inf")

    def scores(self) -> dict[str, float]:
        return {**metrics.summary(self.success, self.precision, self.ious), "fps": self.fps}


def run_sequence(
    tracker: Tracker, seq: Sequence, on_frame: Callable[[], None] | None = None
) -> SequenceResult:
    boxes = np.zeros((len(seq.frames), 4))
    first = seq.image(0)
    tracker.init(first, tuple(seq.groundtruth[0]))
    boxes[0] = seq.groundtruth[0]
    spent = 0.0
    for i in range(1, len(seq.frames)):
        frame = seq.image(i)
        start = time.perf_counter()
        box, _ = tracker.update(frame)
        spent += time.perf_counter() - start
        boxes[i] = box
        if on_frame:
            on_frame()
    result = SequenceResult(seq.name, boxes, spent, len(seq.frames))
    result.success, result.precision, result.ious = metrics.curves(boxes, seq.groundtruth)
    return result


def track_sequence(tracker_name: str, seq: Sequence, nanotrack_dir: Path | None = None) -> SequenceResult:
    """One tracker, built here, on one sequence: the unit of work of a parallel sweep (a Ray task)."""
    from skytrack.agent.trackers import make_tracker

    return run_sequence(make_tracker(tracker_name, nanotrack_dir), seq)


def aggregate(results: list[SequenceResult]) -> dict:
    success = np.mean([r.success for r in results], axis=0)
    precision = np.mean([r.precision for r in results], axis=0)
    frames = sum(r.frames - 1 for r in results)
    spent = sum(r.update_s for r in results)
    return {
        "auc": float(success.mean()),
        "precision20": float(precision[metrics.PRECISION_AT]),
        "mean_iou": float(np.mean([r.ious.mean() for r in results])),
        "fps": frames / spent if spent > 0 else float("inf"),
        "success_curve": success.tolist(),
        "precision_curve": precision.tolist(),
        "sequences": {r.name: r.scores() for r in results},
    }


def machine() -> str:
    import os

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.system()}"


def write_json(report: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1))


def plot(report: dict, folder: Path) -> list[Path]:
    """Success and precision plots of all trackers, one PNG each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for kind, xs, key, score, xlabel in (
        ("success", metrics.IOU_THRESHOLDS, "success_curve", "auc", "overlap threshold (IoU)"),
        (
            "precision",
            metrics.CENTRE_THRESHOLDS,
            "precision_curve",
            "precision20",
            "location error threshold (px)",
        ),
    ):
        fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
        ranked = sorted(report["trackers"].items(), key=lambda kv: -kv[1][score])
        for name, r in ranked:
            ax.plot(xs, r[key], label=f"{name} [{r[score]:.3f}]")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("success rate" if kind == "success" else "precision")
        ax.set_title(f"{kind} plots of OPE ({len(report['sequences'])} sequences)")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left" if kind == "success" else "lower right")
        path = folder / f"{kind}_plot.png"
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)
        out.append(path)
    return out
