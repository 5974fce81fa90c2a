"""Target acquisition: detectors that propose cars and pedestrians for the agent to track.

`Detector.detect(frame) -> list[Detection]` (boxes x, y, w, h in the frame's
pixels). Two behind the same interface:

- `SimDetector`: the project's own, a tiny CenterNet-style network (four
  convolutions, a class heatmap, box size and centre offset at stride 4 of a
  320x240 input) trained on simulator frames by `skytrack train-detector`;
  its weights ship in `agent/weights/detector.pt`.
- `OnnxDetector`: a user-supplied ONNX model for real imagery, run with
  OpenCV's DNN module. The expected output is the common YOLOv8 export layout,
  one tensor (1, 4 + classes, N) of centre x, centre y, width, height (input
  pixels) and per-class scores; `--classes` maps the model's class indices to
  `car` and `pedestrian` (COCO: person 0, car 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from skytrack.agent import WEIGHTS_DIR

CLASSES = ("car", "pedestrian")
INPUT_W, INPUT_H = 320, 240
STRIDE = 4
WEIGHTS = WEIGHTS_DIR / "detector.pt"


@dataclass(frozen=True)
class Detection:
    box: tuple[float, float, float, float]  # x, y, w, h in frame pixels
    kind: str
    score: float

    @property
    def centre(self) -> tuple[float, float]:
        x, y, w, h = self.box
        return x + w / 2, y + h / 2


class Detector(Protocol):
    def detect(self, frame: np.ndarray) -> list[Detection]: ...


class DetectorError(ValueError):
    pass


def nearest(
    detections: list[Detection],
    point: tuple[float, float],
    kind: str | None = None,
    max_distance: float = math.inf,
) -> Detection | None:
    """The detection (of `kind`, if given) whose centre is nearest `point`, within `max_distance` pixels."""
    best, best_d = None, max_distance
    for d in detections:
        if kind is not None and d.kind != kind:
            continue
        dist = math.dist(d.centre, point)
        if dist < best_d:
            best, best_d = d, dist
    return best


# ---------------------------------------------------------------------- the project's network


def build_network():
    import torch.nn as nn

    def block(cin, cout, stride=1, dilation=1):
        return [
            nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        ]

    class TinyCenterNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.body = nn.Sequential(
                *block(3, 12, 2),
                *block(12, 24, 2),
                *block(24, 32),
                *block(32, 32, dilation=2),
                *block(32, 32, dilation=4),
            )
            self.heat = nn.Conv2d(32, len(CLASSES), 1)
            self.size = nn.Conv2d(32, 2, 1)  # log of box width and height, in stride cells
            self.offset = nn.Conv2d(32, 2, 1)  # sub-cell centre offset, 0..1
            nn.init.constant_(self.heat.bias, -2.19)  # prior 0.1: the focal loss starts calm

        def forward(self, x):
            f = self.body(x)
            return self.heat(f), self.size(f), self.offset(f)

    return TinyCenterNet()


def to_input(frame: np.ndarray) -> np.ndarray:
    """BGR uint8 frame -> float32 CHW at the network's input size, scaled to 0..1."""
    small = cv2.resize(frame, (INPUT_W, INPUT_H), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(small.transpose(2, 0, 1), dtype=np.float32) / 255.0


def decode(
    heat: np.ndarray,
    size: np.ndarray,
    offset: np.ndarray,
    sx: float,
    sy: float,
    threshold: float = 0.35,
    top_k: int = 50,
) -> list[Detection]:
    """Peaks of the heatmap (after its sigmoid) that are 3x3 local maxima, as boxes in frame pixels.

    `size` is the raw size head (log cells), `offset` the raw offset head (its sigmoid is the sub-cell
    offset).
    """
    import torch
    import torch.nn.functional as F

    offset = 1.0 / (1.0 + np.exp(-offset))
    h = torch.from_numpy(heat)[None]
    peaks = (h == F.max_pool2d(h, 3, 1, 1)) & (h > threshold)
    found = []
    for c, y, x in torch.nonzero(peaks[0]).tolist():
        score = float(heat[c, y, x])
        cx = (x + float(offset[0, y, x])) * STRIDE * sx
        cy = (y + float(offset[1, y, x])) * STRIDE * sy
        w = math.exp(float(size[0, y, x])) * STRIDE * sx
        hh = math.exp(float(size[1, y, x])) * STRIDE * sy
        found.append(Detection((cx - w / 2, cy - hh / 2, w, hh), CLASSES[c], score))
    found.sort(key=lambda d: -d.score)
    return found[:top_k]


class SimDetector:
    """The project's detector, with the weights it trained on simulator frames."""

    def __init__(self, weights: Path = WEIGHTS, threshold: float = 0.35) -> None:
        import torch

        if not Path(weights).is_file():
            raise DetectorError(f"{weights}: no detector weights (make them with `skytrack train-detector`)")
        self.net = build_network()
        self.net.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        self.net.eval()
        self.threshold = threshold

    def detect(self, frame: np.ndarray) -> list[Detection]:
        import torch

        x = torch.from_numpy(to_input(frame))[None]
        with torch.no_grad():
            heat, size, offset = self.net(x)
        sx, sy = frame.shape[1] / INPUT_W, frame.shape[0] / INPUT_H
        return decode(
            torch.sigmoid(heat)[0].numpy(), size[0].numpy(), offset[0].numpy(), sx, sy, self.threshold
        )


class OnnxDetector:
    """A user's ONNX detector (YOLOv8 export layout) through OpenCV's DNN module."""

    def __init__(
        self,
        path: Path,
        classes: dict[int, str] | None = None,
        input_size: tuple[int, int] = (640, 640),
        threshold: float = 0.35,
        nms: float = 0.5,
    ) -> None:
        path = Path(path)
        if not path.is_file():
            raise DetectorError(f"{path}: no such ONNX file")
        try:
            self.net = cv2.dnn.readNetFromONNX(str(path))
        except cv2.error as exc:
            raise DetectorError(f"{path}: OpenCV cannot load it as ONNX: {exc}") from None
        self.classes = classes or {2: "car", 0: "pedestrian"}  # COCO: car, person
        self.input_size, self.threshold, self.nms = input_size, threshold, nms

    def detect(self, frame: np.ndarray) -> list[Detection]:
        iw, ih = self.input_size
        blob = cv2.dnn.blobFromImage(frame, 1 / 255.0, (iw, ih), swapRB=True, crop=False)
        self.net.setInput(blob)
        out = np.asarray(self.net.forward())
        if out.ndim != 3 or out.shape[0] != 1 or out.shape[1] < 5:
            raise DetectorError(f"expected an output of shape (1, 4 + classes, N), got {out.shape}")
        rows = out[0].T  # N x (4 + classes)
        scores = rows[:, 4:]
        cls = scores.argmax(1)
        best = scores[np.arange(len(rows)), cls]
        keep = [i for i in np.nonzero(best > self.threshold)[0] if int(cls[i]) in self.classes]
        sx, sy = frame.shape[1] / iw, frame.shape[0] / ih
        boxes = [
            [
                float((rows[i, 0] - rows[i, 2] / 2) * sx),
                float((rows[i, 1] - rows[i, 3] / 2) * sy),
                float(rows[i, 2] * sx),
                float(rows[i, 3] * sy),
            ]
            for i in keep
        ]
        picked = (
            cv2.dnn.NMSBoxes(boxes, [float(best[i]) for i in keep], self.threshold, self.nms) if boxes else []
        )
        return [
            Detection(tuple(boxes[j]), self.classes[int(cls[keep[j]])], float(best[keep[j]]))
            for j in np.array(picked).reshape(-1)
        ]


def make_detector(
    onnx: Path | None = None,
    classes: dict[int, str] | None = None,
    input_size: tuple[int, int] = (640, 640),
    threshold: float = 0.35,
) -> Detector:
    if onnx is not None:
        return OnnxDetector(onnx, classes, input_size, threshold=threshold)
    return SimDetector(threshold=threshold)


def export_onnx(weights: Path, path: Path) -> Path:
    """The project's detector as an ONNX file in the YOLOv8 layout that `OnnxDetector` reads.

    Input (1, 3, 240, 320) RGB 0..1; output (1, 4 + 2, cells): centre x, centre y, width,
    height in input pixels, then the car and pedestrian scores (classes 0 and 1).
    """
    import torch

    net = SimDetector(weights).net

    class YoloLayout(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            gy, gx = torch.meshgrid(
                torch.arange(INPUT_H // STRIDE), torch.arange(INPUT_W // STRIDE), indexing="ij"
            )
            self.register_buffer("grid", torch.stack([gx, gy]).float()[None])

        def forward(self, x):
            heat, size, offset = self.net(x[:, [2, 1, 0]])  # trained on BGR
            centre = (self.grid + torch.sigmoid(offset)) * STRIDE
            wh = torch.exp(size) * STRIDE
            out = torch.cat([centre, wh, torch.sigmoid(heat)], 1)
            return out.flatten(2)

    path = Path(path)
    torch.onnx.export(
        YoloLayout().eval(),
        torch.zeros(1, 3, INPUT_H, INPUT_W),
        str(path),
        dynamo=False,
        input_names=["images"],
        output_names=["output0"],
    )
    return path
