"""A tracker checked by the agent's detector: is the target still under the box, and if not, where is it?

Every CHECK_EVERY frames the detector scores the frame. The box's objectness is the best score of the
target's class among detections whose centre lies in the box (the detector run with a low threshold, so
that a dim target still scores). It is judged against the target's usual objectness, a running mean over
the checks that found it, starting from the first frame's box. Below CHECK_RATIO of it on STRIKES checks in
a row, the box is taken to lie on something else, and from then on every check that still finds nothing
under the box looks for the target among the detections around it: the best-scoring detection of the
target's class, at least CHECK_RATIO of the usual objectness, of about the target's size (SIZE_RANGE) and
within REACH sizes of the box. The tracker's box is moved there (`move_to`), on the detector's evidence
alone. A target the detector cannot see at the start (objectness below MIN_USUAL) is not checked, and with
no detector (None) nothing is.

Why: at dusk the Siamese tracker slides off a white car onto the road or pavement beside it, mostly as the
car drives under a tree's crown, and stays there, confident (car-dusk-trees). The Siamese score itself does
not tell the car from that background, so neither its re-detection nor a check that hands the choice back
to it (tried: docs/tracking.md) ends those spells. The detector trained in varied light does tell them:
on probed closed-loop validation frames (seeds 100-108, every 15th frame), the box's objectness on the
dusk car had its 10th percentile at 0.22-0.27 and off it its 90th at 0.03-0.17; when the car came out of
the crown it was detected at 0.15-0.43, 0.8-3.3 box sizes from the drifted box.
"""

from __future__ import annotations

import math

import numpy as np

from skytrack.agent.detector import Detection, Detector
from skytrack.agent.interfaces import Box, Tracker

CHECK_EVERY = 10  # frames (a third of a second at the simulator's 30 Hz)
CHECK_RATIO = 0.5
STRIKES = 2
MIN_USUAL = 0.08
USUAL_RATE = 0.2
DETECT_THRESHOLD = 0.02
REACH = 4.0  # box sizes (the geometric mean of its sides)
SIZE_RANGE = 2.0  # a candidate's size within this factor of the box's, either way


def _centred_in(d: Detection, box) -> bool:
    x, y, w, h = box
    cx, cy = d.centre
    return x <= cx <= x + w and y <= cy <= y + h


def objectness(detections: list[Detection], box, kinds: tuple[str, ...]) -> tuple[float, str | None]:
    """(score, class) of the best detection of one of `kinds` whose centre lies in `box`; (0, None)."""
    best, kind = 0.0, None
    for d in detections:
        if d.kind in kinds and _centred_in(d, box) and d.score > best:
            best, kind = d.score, d.kind
    return best, kind


def candidate(detections: list[Detection], box, kinds: tuple[str, ...], least: float) -> Detection | None:
    """The best-scoring detection of `kinds` outside `box`, scoring at least `least`, of about its size and
    within REACH of its size from its centre; or None."""
    x, y, w, h = box
    size = math.sqrt(w * h)
    centre = (x + w / 2, y + h / 2)
    best = None
    for d in detections:
        if d.kind not in kinds or d.score < least or _centred_in(d, box):
            continue
        ratio = math.sqrt(d.box[2] * d.box[3]) / size
        if not 1 / SIZE_RANGE <= ratio <= SIZE_RANGE or math.dist(d.centre, centre) > REACH * size:
            continue
        if best is None or d.score > best.score:
            best = d
    return best


class DetectorChecked(Tracker):
    """`inner`, with the detector's check; `inner` must have `move_to(box)` (the Siamese tracker has)."""

    def __init__(
        self,
        inner: Tracker,
        detector: Detector | None,
        kinds: tuple[str, ...] = ("car", "pedestrian"),
        name: str | None = None,
    ):
        if not hasattr(inner, "move_to"):
            raise ValueError(f"{inner.name}: the detector check needs a tracker whose box can be moved")
        self.inner, self.detector, self.kinds = inner, detector, kinds
        self.name = name or f"{inner.name}-checked"

    def __getattr__(self, name):  # (the inner tracker's counters: redetections, decided, ...)
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def redetections(self) -> int:
        """The box's jumps: the inner tracker's re-detections and the check's moves (closed-loop counts)."""
        return self.inner.redetections + self.moves

    def init(self, image: np.ndarray, box: Box) -> None:
        self.inner.init(image, box)
        found = self.detector.detect(image) if self.detector is not None else []
        self.usual, kind = objectness(found, box, self.kinds)
        self.kind = (kind,) if kind else self.kinds
        self.checking = self.usual >= MIN_USUAL
        self.frames = self.strikes = self.doubts = self.moves = 0

    def update(self, image: np.ndarray) -> tuple[Box, float]:
        box, confidence = self.inner.update(image)
        self.frames += 1
        if not self.checking or self.frames % CHECK_EVERY or confidence <= 0.0:
            return box, confidence
        found = self.detector.detect(image)
        score, _ = objectness(found, box, self.kind)
        if score >= CHECK_RATIO * self.usual:
            self.strikes = 0
            self.usual += USUAL_RATE * (score - self.usual)
            return box, confidence
        self.strikes += 1
        if self.strikes < STRIKES:
            return box, confidence
        if self.strikes == STRIKES:
            self.doubts += 1
        there = candidate(found, box, self.kind, CHECK_RATIO * self.usual)
        if there is None:
            return box, confidence
        self.moves += 1
        self.strikes = 0
        moved = self.inner.move_to(there.box)
        return tuple(float(v) for v in moved), confidence
