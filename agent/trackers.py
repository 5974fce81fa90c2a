"""The tracker interface and the peer trackers behind it.

Every tracker is `init(frame, box)` / `update(frame) -> (box, confidence)`, as
in the got10k toolkit, with boxes (x, y, w, h) in pixels and frames BGR
uint8 arrays, so trackers are interchangeable in the agent and in evaluation.

Peers: OpenCV's CSRT, KCF and MIL (from opencv-contrib), and NanoTrack
through `cv2.TrackerNano` when its two ONNX files are given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Protocol

import cv2
import numpy as np

Box = tuple[float, float, float, float]


class Tracker(Protocol):
    name: str

    def init(self, frame: np.ndarray, box: Box) -> None: ...

    def update(self, frame: np.ndarray) -> tuple[Box, float]: ...


class TrackerError(ValueError):
    """A tracker that cannot be built as asked; says what is missing."""


class OpenCVTracker:
    """A cv2.Tracker: keeps the last box when the tracker reports a loss (confidence 0)."""

    def __init__(self, name: str, factory: Callable[[], "cv2.Tracker"]) -> None:
        self.name = name
        self._factory = factory
        self._tracker = None
        self._box: Box = (0.0, 0.0, 0.0, 0.0)

    def init(self, frame: np.ndarray, box: Box) -> None:
        self._tracker = self._factory()
        x, y, w, h = (int(round(v)) for v in box)
        self._tracker.init(frame, (x, y, max(1, w), max(1, h)))
        self._box = tuple(float(v) for v in box)

    def update(self, frame: np.ndarray) -> tuple[Box, float]:
        if self._tracker is None:
            raise RuntimeError(f"{self.name}: update() before init()")
        ok, box = self._tracker.update(frame)
        if ok:
            self._box = tuple(float(v) for v in box)
        if not ok:
            return self._box, 0.0
        # only NanoTrack scores its result; OpenCV's other trackers report -1 there
        score = float(self._tracker.getTrackingScore()) if hasattr(self._tracker, "getTrackingScore") else -1.0
        return self._box, score if score >= 0 else 1.0


def _nanotrack(model_dir: Path | None) -> Callable[[], "cv2.Tracker"]:
    if model_dir is None:
        raise TrackerError("nanotrack needs --nanotrack-dir with nanotrack_backbone*.onnx and nanotrack_head*.onnx")
    model_dir = Path(model_dir)
    backbone = sorted(model_dir.glob("*backbone*.onnx"))
    head = sorted(model_dir.glob("*head*.onnx"))
    if not backbone or not head:
        raise TrackerError(f"{model_dir}: expected nanotrack_backbone*.onnx and nanotrack_head*.onnx")

    def make():
        params = cv2.TrackerNano_Params()
        params.backbone = str(backbone[0])
        params.neckhead = str(head[0])
        return cv2.TrackerNano_create(params)

    make()  # fail now, not on the first sequence, if OpenCV cannot load them
    return make


def _csrt_fast() -> "cv2.Tracker":
    """CSRT with a 100-px template and 17 scales instead of 200 and 33: for a live agent on a small computer.

    Measured on the six shared sequences (2-core x86_64, one thread): AUC 0.396
    / P@20 0.631 against the default's 0.445 / 0.674, 2.8x faster per update on
    the simulator's 640x480 frames (13 ms against 37 ms).
    """
    params = cv2.TrackerCSRT_Params()
    params.template_size = 100
    params.number_of_scales = 17
    return cv2.TrackerCSRT_create(params)


PEERS = ("csrt", "csrt-fast", "kcf", "mil", "nanotrack")
OWN = ("dqn", "dqn-adapt", "dqn-pretrained", "dqn-peak", "dqn-norefine", "dqn-peak-norefine", "dqn-scale",
       "dqn-peak-scale")  # the project's tracker (agent.boxdqn) with the box refiner (agent.refiner); its
#     ablations: without the Q-network (peak), without the refiner (norefine); with the scale filter instead
NAMES = OWN + PEERS


def make_tracker(name: str, nanotrack_dir: Path | None = None) -> Tracker:
    """A tracker by its command-line name."""
    if name in OWN:
        from skytrack.agent import boxdqn

        scale = name.endswith("-scale")
        refine = not (scale or name.endswith("-norefine"))
        try:
            if name.startswith("dqn-peak"):
                return boxdqn.DqnTracker(mode="peak", name=name, scale=scale, refine=refine)
            weights = boxdqn.load_weights(boxdqn.PRETRAINED if name == "dqn-pretrained" else boxdqn.WEIGHTS)
            return boxdqn.DqnTracker(weights, name=name, adapt=name == "dqn-adapt", scale=scale, refine=refine)
        except FileNotFoundError as e:
            raise TrackerError(str(e)) from None
    factories: dict[str, Callable[[], Callable[[], "cv2.Tracker"]]] = {
        "csrt": lambda: cv2.TrackerCSRT_create,
        "csrt-fast": lambda: _csrt_fast,
        "kcf": lambda: cv2.TrackerKCF_create,
        "mil": lambda: cv2.TrackerMIL_create,
        "nanotrack": lambda: _nanotrack(nanotrack_dir),
    }
    if name not in factories:
        raise TrackerError(f"unknown tracker {name!r}; known: {', '.join(NAMES)}")
    return OpenCVTracker(name, factories[name]())
