"""The registry of tracking units (TRACKERS): the project's own tracker and its ablations, and the peers.

Every unit is an `agent.interfaces.Tracker` (got10k's `init` / `update`), so
they are interchangeable in the live agent, the evaluations and training;
adding one is one entry in TRACKERS. Peers: OpenCV's CSRT, KCF and MIL (from
opencv-contrib), and NanoTrack v2 through `cv2.TrackerNano` (its two ONNX
files ship in agent/weights/nanotrack-v2, as the project's tracker uses them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from skytrack.agent.interfaces import Box, Tracker


class TrackerError(ValueError):
    """A tracker that cannot be built as asked; says what is missing."""


class OpenCVTracker(Tracker):
    """A cv2.Tracker: keeps the last box when the tracker reports a loss (confidence 0)."""

    def __init__(self, name: str, factory: Callable[[], cv2.Tracker]) -> None:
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
        score = (
            float(self._tracker.getTrackingScore()) if hasattr(self._tracker, "getTrackingScore") else -1.0
        )
        return self._box, score if score >= 0 else 1.0


def _nanotrack(model_dir: Path | None) -> Callable[[], cv2.Tracker]:
    """cv2.TrackerNano on the ONNX files in `model_dir`; by default the ones the project ships."""
    from skytrack.agent.siamdqn.siamese import MODEL_DIR

    model_dir = Path(model_dir) if model_dir is not None else MODEL_DIR
    backbone = sorted(model_dir.glob("*backbone*.onnx"))
    head = sorted(model_dir.glob("*head*.onnx"))
    if not backbone or not head:
        raise TrackerError(
            f"{model_dir} (--nanotrack-dir): expected nanotrack_backbone*.onnx and nanotrack_head*.onnx"
        )

    def make():
        params = cv2.TrackerNano_Params()
        params.backbone = str(backbone[0])
        params.neckhead = str(head[0])
        return cv2.TrackerNano_create(params)

    make()  # fail now, not on the first sequence, if OpenCV cannot load them
    return make


def _csrt_fast() -> cv2.Tracker:
    """CSRT with a 100-px template and 17 scales instead of 200 and 33: for a live agent on a small computer.

    Measured on the six shared sequences (2-core x86_64, one thread): AUC 0.396
    / P@20 0.631 against the default's 0.445 / 0.674, 2.8x faster per update on
    the simulator's 640x480 frames (13 ms against 37 ms).
    """
    params = cv2.TrackerCSRT_Params()
    params.template_size = 100
    params.number_of_scales = 17
    return cv2.TrackerCSRT_create(params)


@dataclass(frozen=True)
class TrackerEntry:
    """One tracking unit: how to build it (`build(nanotrack_dir)`) and what it is, for --help."""

    build: Callable[[Path | None], Tracker]
    about: str


def _own(
    name: str,
    mode: str = "dqn",
    weights: str = "final",
    adapt: bool = False,
    scale: bool = False,
    refine: bool = True,
) -> Callable[[Path | None], Tracker]:
    def build(_: Path | None) -> Tracker:
        from skytrack.agent import boxdqn

        try:
            if mode == "peak":
                return boxdqn.DqnTracker(mode="peak", name=name, scale=scale, refine=refine)
            net = boxdqn.load_weights(boxdqn.PRETRAINED if weights == "pretrained" else boxdqn.WEIGHTS)
            return boxdqn.DqnTracker(net, name=name, adapt=adapt, scale=scale, refine=refine)
        except FileNotFoundError as e:
            raise TrackerError(str(e)) from None

    return build


def _peer(
    name: str, factory: Callable[[Path | None], Callable[[], cv2.Tracker]]
) -> Callable[[Path | None], Tracker]:
    return lambda nanotrack_dir: OpenCVTracker(name, factory(nanotrack_dir))


def _siam(
    name: str, mode: str = "dqn", weights: str = "final", refine: bool = False
) -> Callable[[Path | None], Tracker]:
    def build(_: Path | None) -> Tracker:
        from skytrack.agent import siamdqn

        try:
            if mode == "peak":
                return siamdqn.SiamDqnTracker(mode="peak", name=name, refine=refine)
            path = {"pretrained": siamdqn.PRETRAINED, "refine": siamdqn.REFINE_WEIGHTS}.get(
                weights, siamdqn.WEIGHTS
            )
            return siamdqn.SiamDqnTracker(siamdqn.load_weights(path), name=name, refine=refine)
        except (FileNotFoundError, siamdqn.SiameseError) as e:
            raise TrackerError(str(e)) from None

    return build


def _checked(
    name: str,
    inner: Callable[[Path | None], Tracker],
    follow: bool = False,
    colour: bool = False,
    quick: bool = False,
    ground: bool = False,
) -> Callable[[Path | None], Tracker]:
    def build(nanotrack_dir: Path | None) -> Tracker:
        from skytrack.agent import detector_check
        from skytrack.agent.detector import DetectorError, SimDetector

        try:
            found = SimDetector(threshold=detector_check.DETECT_THRESHOLD)
        except DetectorError as e:
            raise TrackerError(str(e)) from None
        return detector_check.DetectorChecked(
            inner(nanotrack_dir), found, name=name, follow=follow, colour=colour, quick=quick, ground=ground
        )

    return build


TRACKERS: dict[str, TrackerEntry] = {
    "dqn": TrackerEntry(
        _siam("dqn"),
        "the project's tracker (agent.siamdqn): NanoTrack's Siamese cue, a Q-network deciding how far to "
        "believe it",
    ),
    "dqn-checked": TrackerEntry(
        _checked("dqn-checked", _siam("dqn")),
        "dqn checked by the acquisition detector (agent.detector_check): a box left on the background is "
        "moved to the target the detector finds near it",
    ),
    "dqn-followed": TrackerEntry(
        _checked("dqn-followed", _siam("dqn"), follow=True),
        "dqn-checked that also follows the target's own detection through crossings: a box that leaves it "
        "for another car is moved back",
    ),
    "dqn-quick": TrackerEntry(
        _checked("dqn-quick", _siam("dqn"), follow=True, quick=True),
        "dqn-followed checking twice as often, searching near the box first",
    ),
    "dqn-ground": TrackerEntry(
        _checked("dqn-ground", _siam("dqn"), follow=True, quick=True, ground=True),
        "dqn-quick following the target on the ground, from the camera's pose (agent.ground_plane, "
        "agent.ground_track; the flight's default tracking unit)",
    ),
    "dqn-coloured": TrackerEntry(
        _checked("dqn-coloured", _siam("dqn"), follow=True, colour=True),
        "dqn-followed that also checks a coloured target's colours: a box on a car of another colour is "
        "moved to the target (an experiment: no gain on validation seeds, docs/tracking.md)",
    ),
    "dqn-pretrained": TrackerEntry(
        _siam("dqn-pretrained", weights="pretrained"),
        "dqn with its Q-network after supervised pretraining only",
    ),
    "dqn-peak": TrackerEntry(
        _siam("dqn-peak", mode="peak"), "dqn without the Q-network: always follow the Siamese cue's best cell"
    ),
    "dqn-refine": TrackerEntry(
        _siam("dqn-refine", weights="refine", refine=True),
        "dqn with a seventh decision: report the box refiner's reading of the target's edges (own weights)",
    ),
    "dqn-peak-refine": TrackerEntry(
        _siam("dqn-peak-refine", mode="peak", refine=True),
        "dqn-peak reporting the refiner's reading where it read the first frame's target well (cf-dqn's)",
    ),
    "cf-dqn": TrackerEntry(
        _own("cf-dqn"), "the correlation-filter box-action tracker (agent.boxdqn) with its box refiner"
    ),
    "cf-dqn-adapt": TrackerEntry(
        _own("cf-dqn-adapt", adapt=True), "cf-dqn with ADNet's online adaptation on the first frame"
    ),
    "cf-dqn-pretrained": TrackerEntry(
        _own("cf-dqn-pretrained", weights="pretrained"),
        "cf-dqn with the Q-network after supervised pretraining only",
    ),
    "cf-dqn-peak": TrackerEntry(
        _own("cf-dqn-peak", mode="peak"), "cf-dqn without the Q-network: the merged cues' peak"
    ),
    "cf-dqn-norefine": TrackerEntry(_own("cf-dqn-norefine", refine=False), "cf-dqn without the box refiner"),
    "cf-dqn-peak-norefine": TrackerEntry(
        _own("cf-dqn-peak-norefine", mode="peak", refine=False),
        "cf-dqn without the Q-network and the refiner",
    ),
    "cf-dqn-scale": TrackerEntry(
        _own("cf-dqn-scale", scale=True, refine=False),
        "cf-dqn with DSST's scale filter instead of the refiner",
    ),
    "cf-dqn-peak-scale": TrackerEntry(
        _own("cf-dqn-peak-scale", mode="peak", scale=True, refine=False), "cf-dqn-peak with the scale filter"
    ),
    "csrt": TrackerEntry(_peer("csrt", lambda _: cv2.TrackerCSRT_create), "OpenCV's CSRT"),
    "csrt-fast": TrackerEntry(
        _peer("csrt-fast", lambda _: _csrt_fast), "CSRT with a smaller template and fewer scales"
    ),
    "kcf": TrackerEntry(_peer("kcf", lambda _: cv2.TrackerKCF_create), "OpenCV's KCF"),
    "mil": TrackerEntry(_peer("mil", lambda _: cv2.TrackerMIL_create), "OpenCV's MIL"),
    "nanotrack": TrackerEntry(
        _peer("nanotrack", _nanotrack),
        "NanoTrack v2 (cv2.TrackerNano, on the shipped ONNX files or --nanotrack-dir's)",
    ),
}
NAMES = tuple(TRACKERS)


def make_tracker(name: str, nanotrack_dir: Path | None = None) -> Tracker:
    """A tracker by its registry name."""
    entry = TRACKERS.get(name)
    if entry is None:
        raise TrackerError(f"unknown tracker {name!r}; known: {', '.join(NAMES)}")
    return entry.build(nanotrack_dir)
