"""One-pass evaluation of trackers on benchmark sequences (got10k's OTB rules).

Frame 1 initialises the tracker with the ground truth and counts as a result
(IoU 1); every later frame is one `update`. FPS counts `update` time only.
Curves are averaged over sequences; AUC is the mean of the success curve.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skytrack.agent import metrics
from skytrack.agent.datasets import Sequence
from skytrack.agent.interfaces import Tracker


@contextmanager
def repeatable() -> Iterator[None]:
    """The native thread pools (OpenBLAS in NumPy and in OpenCV, OpenMP in torch) at one thread while an
    evaluation runs, so a run gives the same figures in process and as a Ray task (Ray starts its workers
    with OMP_NUM_THREADS=1). Split over two threads, a matrix product sums in another order; that moves a
    box by 1e-9 pixel at the first frame, and a closed-loop run is chaotic enough to grow that into a lost
    target (the PID on look-alikes seed 3 for 60 s: 98.5 % in view on two threads, 19.2 % on one)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


@dataclass
class SequenceResult:
    name: str
    boxes: np.ndarray
    update_s: float
    frames: int
    confidences: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per frame; frame 1: 1
    absent: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # frames without ground truth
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
    confidences = np.ones(len(seq.frames))
    spent = 0.0
    with repeatable():
        tracker.init(seq.image(0), tuple(seq.groundtruth[0]))
        boxes[0] = seq.groundtruth[0]
        for i in range(1, len(seq.frames)):
            frame = seq.image(i)
            start = time.perf_counter()
            box, confidence = tracker.update(frame)
            spent += time.perf_counter() - start
            boxes[i], confidences[i] = box, confidence
            if on_frame:
                on_frame()
    result = SequenceResult(
        seq.name, boxes, spent, len(seq.frames), confidences, ~metrics.valid_frames(seq.groundtruth)
    )
    result.success, result.precision, result.ious = metrics.curves(boxes, seq.groundtruth)
    return result


def track_sequence(tracker_name: str, seq: Sequence, nanotrack_dir: Path | None = None) -> SequenceResult:
    """One tracker, built here, on one sequence: the unit of work of a parallel sweep (a Ray task)."""
    from skytrack.agent.trackers import make_tracker

    return run_sequence(make_tracker(tracker_name, nanotrack_dir), seq)


def aggregate(results: list[SequenceResult]) -> dict:
    report = _summary(results)
    gone = [r for r in results if r.absent.any()]
    if gone:  # the long-term view: sequences where the target leaves the frame or is fully occluded
        summary = _summary(gone)
        conf_absent = np.concatenate([r.confidences[r.absent] for r in gone])
        conf_present = np.concatenate([r.confidences[~r.absent] for r in gone])
        report["with_absent_frames"] = {
            "sequences": [r.name for r in gone],
            **{k: summary[k] for k in ("auc", "precision20", "mean_iou")},
            "absent_frames": int(len(conf_absent)),
            "confidence_absent": float(conf_absent.mean()),
            "confidence_present": float(conf_present.mean()),
        }
    return report


def _summary(results: list[SequenceResult]) -> dict:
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


def tables(report: dict) -> str:
    """Markdown: AUC / P@20 / mean IoU / FPS per tracker, the sequences with absent frames apart, and AUC per
    sequence."""
    ranked = sorted(report["trackers"].items(), key=lambda kv: -kv[1]["auc"])
    lines = [
        f"One-pass evaluation on {len(report['sequences'])} sequences of {report['data']} "
        f"({report['machine']})",
        "",
        "| tracker | AUC | P@20 | mean IoU | FPS |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {n} | {r['auc']:.3f} | {r['precision20']:.3f} | {r['mean_iou']:.3f} | {r['fps']:.0f} |"
        for n, r in ranked
    ]
    gone = [(n, r["with_absent_frames"]) for n, r in ranked if "with_absent_frames" in r]
    if gone:
        lines += [
            "",
            f"Sequences where the target is absent in some frames: {', '.join(gone[0][1]['sequences'])} "
            f"({gone[0][1]['absent_frames']} absent frames; the scores count the frames with ground truth)",
            "",
            "| tracker | AUC | P@20 | confidence while absent | confidence while present |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {n} | {g['auc']:.3f} | {g['precision20']:.3f} | {g['confidence_absent']:.2f} | "
            f"{g['confidence_present']:.2f} |"
            for n, g in gone
        ]
    names = [n for n, _ in ranked]
    lines += ["", "AUC per sequence:", "", "| sequence | " + " | ".join(names) + " |"]
    lines += ["|---" * (len(names) + 1) + "|"]
    for seq in report["sequences"]:
        row = [f"{report['trackers'][n]['sequences'][seq]['auc']:.3f}" for n in names]
        lines.append(f"| {seq} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def plot(report: dict, folder: Path) -> list[Path]:
    """Success and precision plots of all trackers, one PNG each, and the tables (results.md)."""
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
    (folder / "results.md").write_text(tables(report))
    out.append(folder / "results.md")
    return out
