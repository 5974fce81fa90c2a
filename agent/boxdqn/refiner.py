"""The box refiner: a small network that reads where the target's edges are around a tracker's box.

A correlation filter finds the target's position well, but its box keeps the
first frame's aspect and lags a zooming camera. The refiner looks at a crop of
CONTEXT times the box (per axis, resized to INPUT x INPUT pixels) and answers
where the object at its centre lies: centre offset and log width and height,
in units of the box. It is trained on simulator frames (`skytrack
train-refiner`) against the renderer's tight boxes, from boxes moved and
resized the way a tracker errs.

Annotations differ in style (benchmark boxes are looser than the renderer's),
so the tracker uses the refiner relatively (boxdqn.tracker): the first frame's
box against the refiner's answer there gives the sequence's style, which
every later answer is read in. Whether to use it at all is decided per
sequence on the first frame, where the box is known (`check`): the refiner
must bring moved and resized copies of that box back to it as well as it does
on 95 % of the simulator's first frames (the weights carry that figure, from
training); on footage unlike the simulator's it often cannot, and the tracker
then does without it. The tracker reports the refiner's reading and goes on
from its own box; the reading may move the box's centre by a tenth of its size
and scale its sides within the training range (READ_SHIFT, READ_SIZE).

Inference is NumPy only (the weights are an .npz, batch norm folded in).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from skytrack.agent import WEIGHTS_DIR
from skytrack.agent.boxdqn.features import crop
from skytrack.agent.metrics import rect_iou

INPUT = 48
CONTEXT = 2.5
SHIFT = 0.12  # the boxes it learns from and is checked on: centre offset, standard deviation, fraction of the
#               box's width or height (clipped at 3 sigma)
ASPECT = 0.2  # log width and log height apart, standard deviation
SIZE = 0.15  # log size, both axes, standard deviation
CHECK_STARTS = 12
# A tracker reporting its reading bounds it so: the centre moved by at most READ_SHIFT of the box's width or
# height, the width and height scaled by at most exp(READ_SIZE) (the training range: 3 sigma)
READ_SHIFT = 0.1
READ_SIZE = 0.5
CHECK_IOU = 0.84  # used by weights without their own calibration (see check)
CHANNELS = (16, 32, 64, 64)  # 3x3 convolutions, stride 2 each: 48 -> 24 -> 12 -> 6 -> 3
HIDDEN = 64
WEIGHTS = WEIGHTS_DIR / "refiner.npz"


def crop_for(frame: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The refiner's input for a box (x, y, w, h): CONTEXT times the box per axis, INPUT x INPUT BGR uint8."""
    x, y, w, h = box
    return crop(frame, x + w / 2, y + h / 2, w * CONTEXT, h * CONTEXT, INPUT)


def encode(box: np.ndarray, target: np.ndarray) -> np.ndarray:
    """`target` in units of `box`: centre offset (dx / w, dy / h), log(tw / w), log(th / h)."""
    x, y, w, h = box
    tx, ty, tw, th = target
    return np.array(
        [(tx + tw / 2 - x - w / 2) / w, (ty + th / 2 - y - h / 2) / h, math.log(tw / w), math.log(th / h)],
        np.float32,
    )


def decode(box: np.ndarray, code: np.ndarray) -> np.ndarray:
    """The box that `code` describes in units of `box` (encode's inverse)."""
    x, y, w, h = box
    cx, cy = x + w / 2 + code[0] * w, y + h / 2 + code[1] * h
    tw, th = w * math.exp(code[2]), h * math.exp(code[3])
    return np.array([cx - tw / 2, cy - th / 2, tw, th])


def perturb(box: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A box around `box` (x, y, w, h), off in centre and size the way a tracker's box is."""
    x, y, w, h = box
    dx, dy = np.clip(rng.normal(0, SHIFT, 2), -3 * SHIFT, 3 * SHIFT)
    s = np.clip(rng.normal(0, SIZE), -3 * SIZE, 3 * SIZE)
    a = np.clip(rng.normal(0, ASPECT), -3 * ASPECT, 3 * ASPECT)
    bw, bh = w * math.exp(s + a / 2), h * math.exp(s - a / 2)
    cx, cy = x + w / 2 + dx * w, y + h / 2 + dy * h
    return np.array([cx - bw / 2, cy - bh / 2, bw, bh])


def refine(
    net: NumpyRefiner,
    frame: np.ndarray,
    box: np.ndarray,
    code0: np.ndarray,
    shift: float = math.inf,
    size: float = math.inf,
) -> np.ndarray:
    """The box as the refiner reads it, in the sequence's annotation style: its answer less `code0`, its
    answer on the first frame's box; the centre moved by at most `shift` of the box's width and height, each
    of them scaled by at most exp(`size`)."""
    code = net(crop_for(frame, box)) - code0
    return decode(box, np.concatenate([np.clip(code[:2], -shift, shift), np.clip(code[2:], -size, size)]))


def check(net: NumpyRefiner, frame: np.ndarray, box: np.ndarray) -> tuple[float, np.ndarray]:
    """How well the refiner reads this target: the mean IoU with `box` of CHECK_STARTS boxes around it (the
    same ones on every call) after one refinement; and its answer on `box` itself (refine's `code0`)."""
    code0 = net(crop_for(frame, box))
    rng = np.random.default_rng(0)
    starts = [perturb(box, rng) for _ in range(CHECK_STARTS)]
    after = np.array([refine(net, frame, b, code0) for b in starts])
    return float(rect_iou(after, np.tile(box, (len(after), 1))).mean()), code0


def build_network():
    import torch.nn as nn

    layers, cin = [], 3
    for cout in CHANNELS:
        layers += [nn.Conv2d(cin, cout, 3, 2, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
        cin = cout
    side = INPUT // 2 ** len(CHANNELS)
    return nn.Sequential(
        *layers,
        nn.Flatten(),
        nn.Linear(cin * side * side, HIDDEN),
        nn.ReLU(inplace=True),
        nn.Linear(HIDDEN, 4),
    )


def to_tensor(crops):
    """uint8 crops (N, S, S, 3), a torch tensor, -> float (N, 3, S, S), scaled as NumpyRefiner scales them."""
    return crops.permute(0, 3, 1, 2).float() * (1 / 255) - 0.5


def export(net) -> dict[str, np.ndarray]:
    """The network's weights for NumpyRefiner: each convolution with its batch norm folded in, as (9 Cin,
    Cout)
    matrices over (ky, kx, cin) patches; the dense layers transposed, the first reordered to (y, x, c)
    inputs."""
    import torch.nn as nn

    out, k = {}, 0
    mods = list(net)
    for i, m in enumerate(mods):
        if isinstance(m, nn.Conv2d):
            bn = mods[i + 1]
            scale = (bn.weight / (bn.running_var + bn.eps).sqrt()).detach().numpy()
            w = m.weight.detach().numpy() * scale[:, None, None, None]  # (cout, cin, ky, kx)
            out[f"conv{k}.w"] = w.transpose(2, 3, 1, 0).reshape(-1, w.shape[0]).astype(np.float32)
            out[f"conv{k}.b"] = (bn.bias.detach().numpy() - bn.running_mean.detach().numpy() * scale).astype(
                np.float32
            )
            k += 1
    dense = [m for m in mods if isinstance(m, nn.Linear)]
    side, c = INPUT // 2 ** len(CHANNELS), CHANNELS[-1]
    w1 = (
        dense[0]
        .weight.detach()
        .numpy()
        .reshape(-1, c, side, side)
        .transpose(0, 2, 3, 1)
        .reshape(-1, c * side * side)
    )
    out["fc1.w"], out["fc1.b"] = (
        w1.T.astype(np.float32).copy(),
        dense[0].bias.detach().numpy().astype(np.float32),
    )
    out["fc2.w"], out["fc2.b"] = (
        dense[1].weight.detach().numpy().T.astype(np.float32).copy(),
        dense[1].bias.detach().numpy().astype(np.float32),
    )
    return out


class NumpyRefiner:
    """The network's forward pass in NumPy: crop (INPUT, INPUT, 3) uint8 -> code (4,) (see encode)."""

    def __init__(self, weights: dict[str, np.ndarray]) -> None:
        self.check_iou = float(weights.get("check_iou", CHECK_IOU))  # check's answer above which it is used
        self.convs = [(weights[f"conv{k}.w"], weights[f"conv{k}.b"]) for k in range(len(CHANNELS))]
        self.fc1, self.fc2 = (weights["fc1.w"], weights["fc1.b"]), (weights["fc2.w"], weights["fc2.b"])

    def __call__(self, crop: np.ndarray) -> np.ndarray:
        x = crop.astype(np.float32) * np.float32(1 / 255) - np.float32(0.5)
        for w, b in self.convs:
            h, wd = x.shape[0] // 2, x.shape[1] // 2
            p = np.zeros((x.shape[0] + 2, x.shape[1] + 2, x.shape[2]), np.float32)  # (np.pad: 4 times slower)
            p[1:-1, 1:-1] = x
            cols = np.concatenate(
                [p[ky : ky + 2 * h : 2, kx : kx + 2 * wd : 2] for ky in range(3) for kx in range(3)], axis=2
            )
            x = np.maximum(cols.reshape(h * wd, -1) @ w + b, 0).reshape(h, wd, -1)
        z = np.maximum(x.ravel() @ self.fc1[0] + self.fc1[1], 0)
        return z @ self.fc2[0] + self.fc2[1]


def load(path: Path = WEIGHTS) -> NumpyRefiner:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no refiner weights; train them with `skytrack train-refiner`")
    with np.load(path) as z:
        return NumpyRefiner({k: z[k].astype(np.float32) for k in z.files})
