"""The Siamese cue: NanoTrack v2's pretrained backbone and head (Apache-2.0), onnxruntime on one thread.

The backbone turns a 127x127 view of the target into an 8x8x48 template and a square search view around the
last box (255x255) into a 16x16x48 map; the head correlates the two and answers, per cell of the map, how
likely the target is centred there and where its edges are. Both graphs are opened in memory to take
views of other sizes: the tracker's re-detection searches a view twice as wide at the same scale (a 32x32
map). Post-processing is SiamBAN's / NanoTrack's (pysot): a penalty on changes of size and aspect against
the present box, a cosine window against jumps. The raw score map is kept too: the Q-network reads it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from skytrack.agent import WEIGHTS_DIR

MODEL_DIR = WEIGHTS_DIR / "nanotrack-v2"
EXEMPLAR = 127  # template view, pixels
INSTANCE = 255  # full search view, pixels
STRIDE = 16  # pixels of the search view per cell of the score map
CONTEXT = 0.5  # context around the box in both views: (w + h) / 2 added to each side's length


class SiameseError(RuntimeError):
    """The Siamese cue's model files are missing or cannot be loaded; says which."""


def _session(model: bytes | str):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3
    return ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])


def _open_sizes(path: Path, keep: tuple[str, ...] = ()) -> bytes:
    """The graph with the spatial sizes of its inputs and outputs left open (but those named in `keep`): the
    backbone's convolutions take a view of any size."""
    import onnx

    graph = onnx.load(str(path))
    for tensor in (*graph.graph.input, *graph.graph.output):
        if tensor.name in keep:
            continue
        for dim in tensor.type.tensor_type.shape.dim[2:]:
            dim.ClearField("dim_value")
            dim.dim_param = f"{tensor.name}_side"
    del graph.graph.value_info[:]
    return graph.SerializeToString()


def _open_head(path: Path) -> bytes:
    """The head with its search input's size left open. Its pixelwise correlation reshapes the product of
    template and search back to the search's 16x16 cells with a constant; that shape is now read from the
    search's own map (the same numbers at 16x16; tests/test_siamdqn.py checks)."""
    import onnx
    from onnx import helper, numpy_helper

    graph = onnx.load_from_string(_open_sizes(path, keep=("input1",)))
    g = graph.graph
    nodes = []
    for node in g.node:
        if node.op_type == "Reshape" and node.output[0].endswith("/Reshape_2_output_0"):
            branch = node.output[0].split("/")[1]  # corr_pw_cls, corr_pw_reg
            search = f"/{branch}/conv_search/conv_search.0/Conv_output_0"
            nodes += [
                helper.make_node("Shape", [search], [f"{branch}/search_shape"]),
                helper.make_node(
                    "Slice", [f"{branch}/search_shape", "hw_first", "hw_end"], [f"{branch}/search_hw"]
                ),
                helper.make_node(
                    "Concat", ["corr_lead", f"{branch}/search_hw"], [f"{branch}/corr_shape"], axis=0
                ),
            ]
            node.input[1] = f"{branch}/corr_shape"
        nodes.append(node)
    for name, value in (("hw_first", [2]), ("hw_end", [4]), ("corr_lead", [1, -1])):
        g.initializer.append(numpy_helper.from_array(np.array(value, np.int64), name))
    del g.node[:]
    g.node.extend(nodes)
    return graph.SerializeToString()


class SiameseNet:
    """The two ONNX sessions; shared by every tracker of a process (they hold no per-target state)."""

    _cache: dict[Path, SiameseNet] = {}

    def __init__(self, model_dir: Path = MODEL_DIR) -> None:
        backbone, head = model_dir / "nanotrack_backbone_sim.onnx", model_dir / "nanotrack_head_sim.onnx"
        for path in (backbone, head):
            if not path.is_file():
                raise SiameseError(f"{path}: missing (NanoTrack v2's ONNX files ship in {MODEL_DIR})")
        try:
            self.backbone = _session(_open_sizes(backbone))
            self.head = _session(_open_head(head))
        except Exception as e:  # onnx / onnxruntime raise their own types for broken files
            raise SiameseError(f"{model_dir}: cannot load NanoTrack's ONNX files: {e}") from None

    @classmethod
    def shared(cls, model_dir: Path = MODEL_DIR) -> SiameseNet:
        if model_dir not in cls._cache:
            cls._cache[model_dir] = cls(model_dir)
        return cls._cache[model_dir]

    def features(self, view: np.ndarray) -> np.ndarray:
        """The backbone's map of a BGR view (its input: RGB planes, 0..255)."""
        blob = np.empty((1, 3, *view.shape[:2]), np.float32)
        blue, green, red = cv2.split(view)  # a plane each: 8 times faster than numpy's strided copy
        blob[0, 0], blob[0, 1], blob[0, 2] = red, green, blue
        return self.backbone.run(None, {"input": blob})[0]

    def correlate(self, template: np.ndarray, search: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cls, loc = self.head.run(None, {"input1": template, "input2": search})
        return cls[0], loc[0]


def context_side(size: np.ndarray) -> float:
    """The template view's side in frame pixels for a box of this (w, h)."""
    pad = CONTEXT * (size[0] + size[1])
    return math.sqrt((size[0] + pad) * (size[1] + pad))


def view(frame: np.ndarray, centre: np.ndarray, side: float, out: int, fill: tuple) -> np.ndarray:
    """The square of `side` frame pixels around `centre`, resized to out x out; outside the frame: `fill`."""
    scale = out / side
    m = np.array(
        [[scale, 0.0, out / 2 - scale * centre[0]], [0.0, scale, out / 2 - scale * centre[1]]], np.float64
    )
    return cv2.warpAffine(
        frame, m, (out, out), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill
    )


@dataclass
class SiameseCues:
    """One search: per cell of the map, the target's probability and the box it predicts (frame pixels)."""

    score: np.ndarray  # (S, S) softmax probability that the target is centred at the cell
    logits: np.ndarray  # (S, S) its log-odds (the probability saturates near 1: these still tell apart)
    boxes: np.ndarray  # (S, S, 4) x, y, w, h in frame pixels
    scale: float  # search-view pixels per frame pixel
    centre: np.ndarray  # the search view's centre in the frame


class SiameseModel:
    """One target's template and its search around a box; `search` returns the raw cues for one frame."""

    def __init__(self, net: SiameseNet, frame: np.ndarray, box: np.ndarray, zooms=(1.0,)) -> None:
        """`zooms`: the views' widths the search will use, in units of the normal view; one template each,
        so that the target has the same size in the template as in the search view."""
        self.net = net
        self.fill = tuple(float(v) for v in cv2.mean(frame)[:3])
        self.templates = {z: self.template(frame, box, z) for z in zooms}

    def template(self, frame: np.ndarray, box: np.ndarray, zoom: float = 1.0) -> np.ndarray:
        """A template of the target as it looks in `frame` at `box`, for the search view `zoom` times the
        normal one's width."""
        centre, size = box[:2] + box[2:] / 2, box[2:]
        return self.net.features(view(frame, centre, context_side(size) * zoom, EXEMPLAR, self.fill))

    def search(
        self, frame: np.ndarray, box: np.ndarray, zoom: float = 1.0, instance: int = INSTANCE
    ) -> SiameseCues:
        """The cues in a view of `instance` pixels around the box. `zoom` > 1: a view that many times wider
        per side seen at a smaller scale, against the template made at that scale; `instance` > INSTANCE: a
        wider view at the same scale (a larger map)."""
        return self.search_with(frame, box, [self.templates[zoom]], zoom, instance)[0]

    def search_with(
        self, frame: np.ndarray, box: np.ndarray, templates: list, zoom: float = 1.0, instance: int = INSTANCE
    ) -> list[SiameseCues]:
        """`search` with each of `templates` (made at `zoom`'s scale): one backbone run, a head run each."""
        centre, size = box[:2] + box[2:] / 2, box[2:]
        scale = EXEMPLAR / (context_side(size) * zoom)
        side = instance / scale
        feats = self.net.features(view(frame, centre, side, instance, self.fill))
        return [self._cues(self.net.correlate(t, feats), scale, centre, instance) for t in templates]

    @staticmethod
    def _cues(head: tuple, scale: float, centre: np.ndarray, instance: int) -> SiameseCues:
        cls, loc = head
        logits = cls[1] - cls[0]
        score = 1.0 / (1.0 + np.exp(-logits))  # the two-way softmax's second channel
        n = score.shape[0]
        grid = (np.arange(n) - n // 2) * STRIDE + instance // 2  # cell centres in search-view pixels
        gx, gy = np.meshgrid(grid, grid)
        x1, y1, x2, y2 = gx - loc[0], gy - loc[1], gx + loc[2], gy + loc[3]
        # to frame pixels
        bx = centre[0] + ((x1 + x2) / 2 - instance / 2) / scale
        by = centre[1] + ((y1 + y2) / 2 - instance / 2) / scale
        bw, bh = np.maximum(x2 - x1, 1.0) / scale, np.maximum(y2 - y1, 1.0) / scale
        boxes = np.stack([bx - bw / 2, by - bh / 2, bw, bh], axis=-1)
        return SiameseCues(score, logits, boxes, scale, centre)


@functools.cache
def _hanning(n: int) -> np.ndarray:
    """The n x n cosine window (computed once per size)."""
    return np.outer(np.hanning(n), np.hanning(n))


def penalised(cues: SiameseCues, size: np.ndarray, penalty_k: float, window: float) -> tuple:
    """SiamBAN's post-processing: (pscore, penalty); pscore mixes the penalised score with a cosine window."""
    w, h = cues.boxes[..., 2], cues.boxes[..., 3]

    def sz(a, b):
        pad = (a + b) * 0.5
        return np.sqrt((a + pad) * (b + pad))

    s_c = sz(w, h) / sz(size[0], size[1])
    s_c = np.maximum(s_c, 1.0 / s_c)
    r_c = (size[0] / size[1]) / (w / h)
    r_c = np.maximum(r_c, 1.0 / r_c)
    penalty = np.exp(-(r_c * s_c - 1.0) * penalty_k)
    pscore = penalty * cues.score * (1 - window) + _hanning(cues.score.shape[0]) * window
    return pscore, penalty
