"""The project's own tracker: box actions chosen by a recurrent Deep Q-Network (ADNet's action set).

Per frame the tracker computes, once, two generic appearance cues that it
adapts online to the target, so that nothing in them is specific to the
simulator's look:

- a discriminative correlation filter (multi-channel, DSST's closed form) over
  gradient-orientation, brightness and colour-opponent cells, learnt from the
  target's cells only (the window around them masked out) and evaluated in a
  search window around the last box at three scales: a response map per scale;
- a colour model: the probability that a pixel's colour belongs to the target
  rather than its surroundings (histograms of the box and of a ring around it).

The box starts at the filter's best scale, where its response merged with the
colour model's (Staple's merge) peaks; then the Q-network (LSTM 64 -> Dense 32
relu -> one Q value per action) moves it with the seed's actions (left, right,
up, down, the same moves twice as far, scale up, scale down, stop) until it
stops or has taken MAX_STEPS. Its input is only what those cues say around the
current box (the three response maps sampled on a 5x5 grid of action steps,
the colour evidence of each action's outcome, where the global peak lies) and
the recent actions, so the network trained on simulator sequences sees the
same kind of numbers on real footage. With `refine` (tracker `dqn`), the box
reported is the box refiner's reading of the target's edges around the box the
tracker goes on from (agent.refiner: a small network trained on simulator
crops, used in a sequence only when its check on the first frame passes). With
`scale` (tracker `dqn-scale`, instead of the refiner), a
scale filter (DSST's, one per axis) then sets the width and height of the box
where it stands, so that the box follows the target's size and aspect (a car
turning, a person seen ever more obliquely; ADNet's scale actions keep the
aspect): it scores higher on the benchmarks but loses the car more often in
closed-loop flight, so it is not the default. When the filter's peak-to-sidelobe
ratio, or its peak against the peak's running mean, says the target is lost, the box stays where the
target was last seen, the models stop adapting, and re-detection searches windows on a ring around it (wider
with every lost frame) until a clear peak of the target's colours reappears.

Inference is NumPy only (the weights are an .npz of the trained network).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from skytrack.agent import WEIGHTS_DIR

Box = tuple[float, float, float, float]

ACTIONS = ("left", "right", "up", "down", "left2", "right2", "up2", "down2", "bigger", "smaller", "stop")
N_ACTIONS = len(ACTIONS)
STOP = ACTIONS.index("stop")
MOVE = 0.05  # a single move, as a fraction of the box's width or height; double moves are twice as far
SCALE = 1.05
MAX_STEPS = 6
HISTORY = 3  # past actions in the state, one-hot

GRID = 32  # filter cells per side of the search window
CELL = 4
PATCH = GRID * CELL
SEARCH = 2.0  # search window side at the first frame, in units of the context-padded box (SiamFC's
#               sqrt((w+p)(h+p)), p = (w+h)/2); afterwards its width and height follow the box's
Q = 1.04
SIZES = ((1.0, 1.0), (Q, Q), (1 / Q, 1 / Q))  # (width, height) factors searched per frame
SCALE_PENALTY = 0.98  # a new size's peak must beat the present size's by this factor (SiamFC's penalty):
#                       without it, the box of a car turning at a crossing grew over the road
MAX_ASPECT_CHANGE = 3.0  # the box's aspect ratio stays within this factor of the first frame's
LAMBDA = 1e-2
FILTER_RATE = 0.02
COLOUR_RATE = 0.04
COLOUR_MERGE = 0.3  # the position: this much of the colour model's response, the rest the filter's (Staple's merge)
SIGMA = 0.1  # label width, fraction of the target's size in cells
LOST_PSR = 4.0  # below: no adaptation, and re-detection starts on the next frame
FOUND_PSR = 6.0  # re-detection accepts a peak this clear
LOST_PEAK = 0.35  # ... or a peak this much lower than its running mean while tracking: lost
FOUND_PEAK = 0.7  # re-detection accepts a peak this high against that mean
FOUND_COLOUR = 0.6  # ... whose box is this target-coloured against the running mean while tracking
PEAK_RATE = 0.1
SEARCH_RINGS = 3  # re-detection looks ever further around the last box, up to this many windows away
RING_FRAMES = 10  # ... one window further every this many lost frames (1/3 s at 30 Hz)
BINS = 9
SCALE_STEPS = 9  # the scale filter (ScaleModel): samples per axis, SCALE_STEP apart (+-31 %: at 10 frames a
SCALE_STEP = 1.07  # second sizes change fast; DSST's own 33 samples 1.02 apart covered too little here)
SCALE_AREA = 400  # each sample resized to a template of about this many pixels
SCALE_SIGMA = 1.0  # label width, in samples
SCALE_RATE = 0.025  # DSST's learning rate
SCALE_LAMBDA = 1e-2
COLOUR_BITS = 3  # 8 levels per channel, 512 colours

REFINE_SHIFT = 0.1  # the refiner may move the reported box's centre by this much of its width or height
REFINE_SIZE = 0.5  # ... and its width and height by this factor's log at most (its training range: 3 sigma)

ADAPT_VIEWS, ADAPT_STARTS, ADAPT_STEPS, ADAPT_LR, ADAPT_SEED = 8, 6, 40, 0.2, 0  # online adaptation at init

OFFSETS = np.array([-2, -1, 0, 1, 2], float)
WIDE = 0.25  # the wide view of the response: 5x5 samples this many box sizes apart
COLOUR_GRID = 6  # the colour model's target probability, averaged on 6x6 cells over the box grown 1.6 times
COLOUR_SPAN = 1.6
STATE_SIZE = (len(SIZES) * 25 + 25 + 3 + N_ACTIONS + 2 + COLOUR_GRID**2 + 2 + HISTORY * N_ACTIONS + 1)
WEIGHTS = WEIGHTS_DIR / "tracker_dqn.npz"
PRETRAINED = WEIGHTS_DIR / "tracker_dqn_pretrained.npz"  # after supervised pretraining only (the ablation)


def _action_table() -> np.ndarray:
    """Per action: (dx / w, dy / h, scale factor)."""
    table = np.zeros((N_ACTIONS, 3))
    table[:, 2] = 1.0
    for a, name in enumerate(ACTIONS):
        step = MOVE * (2 if name.endswith("2") else 1)
        base = name.rstrip("2")
        table[a, 0] = {"left": -step, "right": step}.get(base, 0.0)
        table[a, 1] = {"up": -step, "down": step}.get(base, 0.0)
        table[a, 2] = {"bigger": SCALE, "smaller": 1 / SCALE}.get(name, 1.0)
    return table


ACTION_TABLE = _action_table()


def _moved(box: np.ndarray, dx, dy, f) -> np.ndarray:
    """The box (x, y, w, h) moved by (dx w, dy h) and scaled by f about its centre; dx, dy, f scalars or arrays."""
    x, y, w, h = box
    return np.stack(np.broadcast_arrays(x + dx * w + (1 - f) * w / 2, y + dy * h + (1 - f) * h / 2, w * f, h * f),
                    axis=-1)


def apply_actions(box: np.ndarray) -> np.ndarray:
    """(N_ACTIONS, 4): the box (x, y, w, h) after each action; scaling keeps the centre."""
    return _moved(box, *ACTION_TABLE.T)


def apply_action(box: np.ndarray, action: int) -> np.ndarray:
    """The box (x, y, w, h) after one action."""
    return _moved(box, *ACTION_TABLE[action])


EXPERT_MARGIN = 0.02


def expert_action(box: np.ndarray, gt: np.ndarray) -> int:
    """The action whose box overlaps `gt` most; stop unless one raises the overlap by EXPERT_MARGIN
    (smaller gains are within the ground truth's own noise, and would teach restlessness)."""
    from skytrack.agent.metrics import rect_iou

    ious = rect_iou(apply_actions(box), np.tile(gt, (N_ACTIONS, 1)))
    ious[STOP] += EXPERT_MARGIN
    return int(ious.argmax())


def _hann(n: int) -> np.ndarray:
    h = np.hanning(n + 2)[1:-1]
    return np.outer(h, h).astype(np.float32)


HANN = _hann(GRID)
_SLOTS = 2 * BINS + 2  # per cell: orientations 0 .. 2 pi in BINS / pi steps, and the upper neighbour of the last


def _cell_index(ph: int, pw: int, cell: int) -> np.ndarray:
    """Per pixel of a ph x pw image, _SLOTS times the index of its cell (row-major)."""
    rows, cols = np.arange(ph) // cell, np.arange(pw) // cell
    return ((rows[:, None] * (pw // cell) + cols[None, :]) * _SLOTS).ravel().astype(np.intp)


_CELL_INDEX: dict[tuple[int, int, int], np.ndarray] = {}
_LAB_SCALE = np.array([1 / 100, 2 / 255, 2 / 255], np.float32)  # float Lab to the units of 8-bit Lab / 255,
#                                                                 times the opponent channels' weight 2


def cell_features(image: np.ndarray, cell: int = CELL) -> np.ndarray:
    """(H, W, 3) BGR uint8, H and W multiples of `cell` -> (H / cell, W / cell, BINS + 3) float32 cells:
    gradient orientation (unsigned, soft-binned, contrast-normalised per cell), brightness and two
    colour-opponent channels (Lab, relative to the image's mean)."""
    ph, pw = image.shape[:2]
    gh, gw = ph // cell, pw // cell
    key = (ph, pw, cell)
    if key not in _CELL_INDEX:
        _CELL_INDEX[key] = _cell_index(ph, pw, cell)
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    unit = 1 / (255 * cell * cell)  # grey levels in 0 .. 1; cells hold the mean over their pixels
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=1, scale=unit)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=1, scale=unit)
    mag, ang = cv2.cartToPolar(gx, gy)
    mag, pos = mag.ravel(), ang.ravel()
    pos *= np.float32(BINS / math.pi)  # 0 .. 2 BINS: the bins' slots; unsigned orientation folds them below
    frac, whole = np.modf(pos)
    slot = _CELL_INDEX[key] + whole.astype(np.intp)
    upper = mag * frac  # soft binning: this much to the next slot up, the rest to the slot
    n = gh * gw * _SLOTS
    slots = np.bincount(slot, mag - upper, n)
    slots[1:] += np.bincount(slot, upper, n)[:-1]
    slots = slots.reshape(gh, gw, _SLOTS)
    cells = (slots[:, :, :BINS] + slots[:, :, BINS:2 * BINS]).astype(np.float32)
    cells[:, :, :2] += slots[:, :, 2 * BINS:]  # orientation 2 pi (and its upper neighbour) is 0
    cells /= np.sqrt((cells * cells).sum(axis=2, keepdims=True)) + 0.02
    cells *= 0.5
    small = cv2.resize(image, (gw, gh), interpolation=cv2.INTER_AREA).astype(np.float32) * (1 / 255)
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2Lab)
    lab -= np.array(cv2.mean(lab)[:3], np.float32)
    lab *= _LAB_SCALE
    return np.concatenate([cells, lab], axis=2)


def features(patch: np.ndarray) -> np.ndarray:
    """(PATCH, PATCH, 3) BGR uint8 -> (GRID, GRID, BINS + 3) cell features (cell_features), Hann-windowed."""
    return cell_features(patch) * HANN[:, :, None]


def _square_side(box: np.ndarray) -> float:
    w, h = box[2], box[3]
    p = (w + h) / 2
    return math.sqrt((w + p) * (h + p)) * SEARCH


def crop(frame: np.ndarray, cx: float, cy: float, side_x: float, side_y: float,
         size: int | tuple[int, int] = PATCH) -> np.ndarray:
    """The window side_x x side_y pixels centred on (cx, cy), resized to size x size (or size = (width,
    height)); edges replicated. A window more than twice the output is first shrunk by an integer factor
    (area filter), its region only."""
    out_w, out_h = (size, size) if isinstance(size, int) else size
    s_x, s_y = out_w / side_x, out_h / side_y
    k = int(1 / max(s_x, s_y)) if max(s_x, s_y) < 0.5 else 1
    ox = oy = 0.0
    if k > 1:
        h, w = frame.shape[:2]
        x0 = max(0, int(math.floor(cx - side_x / 2)) - k)
        y0 = max(0, int(math.floor(cy - side_y / 2)) - k)
        x1 = min(w, int(math.ceil(cx + side_x / 2)) + k)
        y1 = min(h, int(math.ceil(cy + side_y / 2)) + k)
        x1, y1 = x0 + (x1 - x0) // k * k, y0 + (y1 - y0) // k * k
        if x1 > x0 and y1 > y0:
            frame = cv2.resize(frame[y0:y1, x0:x1], ((x1 - x0) // k, (y1 - y0) // k), interpolation=cv2.INTER_AREA)
            ox, oy = x0 + (k - 1) / 2, y0 + (k - 1) / 2  # small pixel i is centred on frame pixel ox + k i
        else:
            k = 1
    m = np.array([[s_x * k, 0, s_x * (ox - cx) + out_w / 2], [0, s_y * k, s_y * (oy - cy) + out_h / 2]], np.float32)
    return cv2.warpAffine(frame, m, (out_w, out_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _label(tw: float, th: float) -> np.ndarray:
    """The filter's desired response, a Gaussian peaked at zero displacement, as a half spectrum (rfft2)."""
    sigma = SIGMA * math.sqrt(tw * th)
    d = np.fft.fftfreq(GRID, 1 / GRID)
    g = np.exp(-(d[:, None] ** 2 + d[None, :] ** 2) / (2 * max(sigma, 0.5) ** 2))
    return np.fft.rfft2(g)


# in the half spectrum, (-1) ** (u + v) shifts by GRID/2 cells each way: the response comes out fftshift-ed
_SHIFT = np.where((np.arange(GRID)[:, None] + np.arange(GRID // 2 + 1)) % 2, -1, 1).astype(np.float32)


def _target_mask(tw: float, th: float) -> np.ndarray:
    """(GRID, GRID): 1 on the target's cells (tw x th, centred), falling to 0 over the two cells around them.
    The filter learns from the target alone: learnt from the whole window, it matched the background
    (a kerb, road markings) as well, and with a still camera held the box while the target walked on."""
    d = np.abs(np.arange(GRID) + 0.5 - GRID / 2)
    mx, my = np.clip((tw / 2 + 1 - d) / 2, 0, 1), np.clip((th / 2 + 1 - d) / 2, 0, 1)
    return np.outer(my, mx).astype(np.float32)


def _clamp(x, lo, hi):
    """x within [lo, hi] (np.clip of one number, without its overhead; NaN stays NaN)."""
    return lo if x < lo else hi if x > hi else x


def _corner(a: np.ndarray, n: int) -> np.ndarray:
    """Coordinates rounded to integral-image indices 0 .. n."""
    return np.minimum(np.maximum(np.rint(a), 0), n).astype(np.intp)


def _vertex(a: float, b: float, c: float) -> float:
    """Where the parabola through (-1, a), (0, b), (1, c) peaks, within +-0.5."""
    den = a - 2 * b + c
    return 0.0 if abs(den) < 1e-9 else _clamp(float(0.5 * (a - c) / den), -0.5, 0.5)


def _subpixel(r: np.ndarray, i: int, j: int) -> tuple[float, float]:
    n = r.shape[0]
    dy = _vertex(r[(i - 1) % n, j], r[i, j], r[(i + 1) % n, j])
    dx = _vertex(r[i, (j - 1) % n], r[i, j], r[i, (j + 1) % n])
    return i + dy, j + dx


def psr(r: np.ndarray, i: int, j: int) -> float:
    """Peak-to-sidelobe ratio of a response map, excluding 5x5 cells around the peak."""
    n = r.shape[0]
    r = r.astype(np.float64)
    peak = r[(np.arange(i - 2, i + 3) % n)[:, None], np.arange(j - 2, j + 3) % n]
    m = r.size - peak.size  # the sidelobe's sums: the whole map's, less the peak's
    mean = (r.sum() - peak.sum()) / m
    var = ((r * r).sum() - (peak * peak).sum()) / m - mean * mean
    return float((r[i, j] - mean) / (math.sqrt(max(var, 0.0)) + 1e-6))


@dataclass
class FrameCues:
    """What the appearance models say about one frame, in frame coordinates."""

    responses: np.ndarray  # the filter's (len(SIZES), GRID, GRID), shifted: zero displacement at (GRID/2, GRID/2)
    centre: tuple[float, float]  # window centre, frame pixels
    sides: tuple[float, float]  # window width and height at SIZES[0], frame pixels
    peak: np.ndarray  # the box (x, y, w, h) at the best size, where filter and colour model merged peak
    psr: float  # of the filter's best response
    fg_integral: np.ndarray  # integral image of the colour model's target probability over the SIZES[0] window
    norm: float  # the best response value (states divide by it)


class Appearance:
    """The online correlation filter and colour model. The search window's width and height scale with the
    box's, which keeps the target on the same cells as in the first frame while the box keeps its aspect.
    keep_shape (for the scale filter, which changes the aspect): the window scales with the box's area and
    keeps the first frame's shape, so the filter sees the target's new shape and learns it slowly (a window
    stretched with the box showed it a squashed target; in closed loop, when a look-alike passed, the box
    then grew frame after frame at full confidence)."""

    def __init__(self, keep_shape: bool = False) -> None:
        self.keep_shape = keep_shape
        self.num: np.ndarray | None = None  # the filter's numerator and denominator (MOSSE), half spectra
        self.den: np.ndarray | None = None
        self.filter: np.ndarray | None = None  # conj(num) / (den + LAMBDA), shifted: what a window is correlated with
        self.fg = np.ones(1 << (3 * COLOUR_BITS), np.float32)
        self.bg = np.ones(1 << (3 * COLOUR_BITS), np.float32)
        self.label: np.ndarray | None = None
        self.mask: np.ndarray | None = None
        self.ref = np.ones(3)  # first box's width, height and the window side then

    def window(self, box: np.ndarray) -> tuple[float, float]:
        if self.keep_shape:
            side = self.ref[2] * math.sqrt(box[2] * box[3] / (self.ref[0] * self.ref[1]))
            return side, side
        return self.ref[2] * box[2] / self.ref[0], self.ref[2] * box[3] / self.ref[1]

    def learn(self, frame: np.ndarray, box: np.ndarray, rate: float) -> None:
        if self.label is None or rate >= 1.0:
            side = _square_side(box)
            self.ref = np.array([box[2], box[3], side])
            self.label = _label(box[2] * GRID / side, box[3] * GRID / side)
            self.mask = _target_mask(box[2] * GRID / side, box[3] * GRID / side)
        cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
        patch = crop(frame, cx, cy, *self.window(box))
        # the features are real: their spectra are Hermitian, and the half spectra (rfft2) carry them whole
        f = np.fft.rfft2(features(patch) * self.mask[:, :, None], axes=(0, 1))
        num = np.conj(self.label)[:, :, None] * f
        den = (f.real * f.real + f.imag * f.imag).sum(axis=2)
        if self.num is None or rate >= 1.0:
            self.num, self.den = num, den
        else:
            self.num = (1 - rate) * self.num + rate * num
            self.den = (1 - rate) * self.den + rate * den
        self.filter = np.conj(self.num) * (_SHIFT / (self.den + LAMBDA))[:, :, None]
        self._learn_colour(patch, box[2:] * PATCH / np.array(self.window(box)), 1.0 if rate >= 1.0 else COLOUR_RATE)

    def _learn_colour(self, patch: np.ndarray, size: np.ndarray, rate: float) -> None:
        idx = _colour_index(patch)
        w, h = size  # the box, in the patch
        x0, y0 = int(round(PATCH / 2 - w / 2)), int(round(PATCH / 2 - h / 2))
        x1, y1 = int(round(PATCH / 2 + w / 2)), int(round(PATCH / 2 + h / 2))
        inside = np.zeros((PATCH, PATCH), bool)
        inside[max(0, y0):max(0, y1), max(0, x0):max(0, x1)] = True
        n = 1 << (3 * COLOUR_BITS)
        fg = np.bincount(idx[inside], minlength=n).astype(np.float32)
        bg = np.bincount(idx[~inside], minlength=n).astype(np.float32)
        fg /= max(fg.sum(), 1.0)
        bg /= max(bg.sum(), 1.0)
        self.fg = (1 - rate) * self.fg / max(self.fg.sum(), 1e-9) + rate * fg
        self.bg = (1 - rate) * self.bg / max(self.bg.sum(), 1e-9) + rate * bg

    def cues(self, frame: np.ndarray, box: np.ndarray, sizes: int = len(SIZES)) -> FrameCues:
        """The filter's responses for the first `sizes` of SIZES around the box, its best peak, the colour map."""
        cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
        sx, sy = self.window(box)
        resp = np.zeros((len(SIZES), GRID, GRID), np.float32)
        best, best_score, best_k, best_ij = -np.inf, -np.inf, 0, (0, 0)
        colour_patch = None
        for k, (fx, fy) in enumerate(SIZES[:sizes]):
            patch = crop(frame, cx, cy, sx * fx, sy * fy)
            if k == 0:
                colour_patch = patch
            z = np.fft.rfft2(features(patch), axes=(0, 1))
            # the filter is shifted: zero displacement comes out at (GRID/2, GRID/2)
            resp[k] = r = np.fft.irfft2((self.filter * z).sum(axis=2), (GRID, GRID))
            i, j = np.unravel_index(int(r.argmax()), r.shape)
            score = r[i, j] * (1.0 if k == 0 else SCALE_PENALTY)
            if score > best_score:
                best, best_score, best_k, best_ij = float(r[i, j]), score, k, (int(i), int(j))
        fx, fy = SIZES[best_k]
        w, h = box[2] * fx, box[3] * fy
        prob = self.fg / (self.fg + self.bg + 1e-6)
        integral = cv2.integral(prob[_colour_index(colour_patch)].astype(np.float64))
        cue_psr = psr(resp[best_k], *best_ij)
        # the position, as in Staple: the best size's filter response merged with the colour model's
        fused = (1 - COLOUR_MERGE) * resp[best_k] + COLOUR_MERGE * _colour_response(integral, fx, fy, w / sx, h / sy)
        i, j = _subpixel(fused, *np.unravel_index(int(fused.argmax()), fused.shape))
        px, py = cx + (j - GRID / 2) * sx * fx / GRID, cy + (i - GRID / 2) * sy * fy / GRID
        return FrameCues(resp, (cx, cy), (sx, sy), np.array([px - w / 2, py - h / 2, w, h]),
                         cue_psr, integral, max(best, 1e-6))


class ScaleModel:
    """DSST's scale filter, one per axis, so that the box's aspect can follow the target's (a car turning, a
    person seen ever more obliquely). Per axis, SCALE_STEPS samples of the box region, its width (or height)
    scaled by SCALE_STEP ** k, are resized to one template (the first box's aspect, SCALE_AREA pixels); a 1-D
    correlation filter over the samples' cell features answers which factor matches the target best."""

    def __init__(self, box: np.ndarray) -> None:
        k = math.sqrt(SCALE_AREA / (box[2] * box[3]))
        self.size = (max(2, round(box[2] * k / CELL)) * CELL, max(2, round(box[3] * k / CELL)) * CELL)
        n = SCALE_STEPS
        d = np.arange(n) - n // 2
        self.factors = SCALE_STEP ** d
        self.label = np.conj(np.fft.fft(np.exp(-0.5 * d * d / SCALE_SIGMA ** 2)))[:, None]
        self.window = np.hanning(n + 2)[1:-1, None].astype(np.float32)
        self.num: np.ndarray | None = None
        self.den: np.ndarray | None = None
        # every sample is read from one crop of the box grown by the largest factor (base_size pixels), through
        # one map: the samples stacked, width axis then height axis, each tw x th
        tw, th = self.size
        self.top = top = self.factors[-1]
        self.base_size = (round(tw * top), round(th * top))
        bw, bh = self.base_size[0] / top, self.base_size[1] / top  # the box, in base pixels
        u, v = np.meshgrid(np.arange(tw) + 0.5 - tw / 2, np.arange(th) + 0.5 - th / 2)
        fx = np.concatenate([self.factors, np.ones(n)])[:, None, None]
        fy = np.concatenate([np.ones(n), self.factors])[:, None, None]
        self.map_x = (self.base_size[0] / 2 - 0.5 + u * bw * fx / tw).astype(np.float32).reshape(-1, tw)
        self.map_y = (self.base_size[1] / 2 - 0.5 + v * bh * fy / th).astype(np.float32).reshape(-1, tw)

    def _samples(self, frame: np.ndarray, box: np.ndarray) -> np.ndarray:
        """(2, SCALE_STEPS, D) spectra (over the scale axis) of the samples, width axis then height axis."""
        cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
        base = crop(frame, cx, cy, box[2] * self.top, box[3] * self.top, self.base_size)
        tiles = cv2.remap(base, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        x = cell_features(tiles).reshape(2, SCALE_STEPS, -1) * self.window
        return np.fft.fft(x, axis=1)

    def learn(self, frame: np.ndarray, box: np.ndarray, rate: float) -> None:
        """Learn the target's samples around the box (DSST samples again at the box it settled on: learning
        the detection's samples, shifted by the factors found, lost AUC on the benchmark sequences)."""
        f = self._samples(frame, box)
        num, den = self.label * f, (f.real ** 2 + f.imag ** 2).sum(axis=2)
        if self.num is None or rate >= 1.0:
            self.num, self.den = num, den
        else:
            self.num = (1 - rate) * self.num + rate * num
            self.den = (1 - rate) * self.den + rate * den

    def factors_at(self, frame: np.ndarray, box: np.ndarray) -> tuple[float, float]:
        """The factors for the box's width and height that match the target best."""
        z = self._samples(frame, box)
        r = np.fft.ifft((np.conj(self.num) * z).sum(axis=2) / (self.den + SCALE_LAMBDA), axis=1).real
        out = []
        for resp in r:
            k = int(resp.argmax())
            off = 0.0 if k in (0, SCALE_STEPS - 1) else _vertex(resp[k - 1], resp[k], resp[k + 1])
            out.append(SCALE_STEP ** (k + off - SCALE_STEPS // 2))
        return out[0], out[1]


_CELL_OFFSETS = (np.arange(GRID) - GRID / 2) * (PATCH / GRID)  # each response cell's displacement, patch pixels


def _colour_response(integral: np.ndarray, fx: float, fy: float, bw: float, bh: float) -> np.ndarray:
    """(GRID, GRID): the colour model's mean target probability in a box bw x bh (fractions of the window)
    centred on each cell of the filter's response map at size (fx, fy), laid out like that map."""
    u, v = _CELL_OFFSETS * fx + PATCH / 2, _CELL_OFFSETS * fy + PATCH / 2
    hw, hh = bw * PATCH / 2, bh * PATCH / 2
    # the boxes' columns depend on the cell's column only, their rows on its row: rows and columns broadcast
    u, v = u[None, :], v[:, None]
    return _box_mean(integral, u - hw, v - hh, u + hw, v + hh).astype(np.float32)


def _colour_index(patch: np.ndarray) -> np.ndarray:
    q = (patch >> (8 - COLOUR_BITS)).astype(np.int32)
    return (q[:, :, 0] << (2 * COLOUR_BITS)) | (q[:, :, 1] << COLOUR_BITS) | q[:, :, 2]


def _box_mean(integral: np.ndarray, x0, y0, x1, y1) -> np.ndarray:
    n = integral.shape[0] - 1
    x0, x1, y0, y1 = _corner(x0, n), _corner(x1, n), _corner(y0, n), _corner(y1, n)
    total = integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
    area = np.maximum((x1 - x0) * (y1 - y0), 1)
    return total / area


def _in_patch(cues: FrameCues, boxes: np.ndarray) -> tuple[np.ndarray, ...]:
    """Corners x0, y0, x1, y1 of boxes (N, 4) in frame pixels, in the pixels of the cues' colour patch."""
    psx, psy = PATCH / cues.sides[0], PATCH / cues.sides[1]
    x0 = (boxes[:, 0] - cues.centre[0]) * psx + PATCH / 2
    y0 = (boxes[:, 1] - cues.centre[1]) * psy + PATCH / 2
    return x0, y0, x0 + boxes[:, 2] * psx, y0 + boxes[:, 3] * psy


def colour_score(cues: FrameCues, box: np.ndarray) -> float:
    """The colour model's mean target probability inside `box` (frame pixels), within the cues' window."""
    return float(_box_mean(cues.fg_integral, *_in_patch(cues, np.asarray(box)[None]))[0])


def _bilinear(maps: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """maps (K, G, G) sampled at (row v[k], column u[k]) for each map k; u, v (K, N); outside: 0."""
    k, g = maps.shape[0], maps.shape[1]
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = u - u0, v - v0
    flat = maps.reshape(k, -1)
    rows = np.arange(k)[:, None]
    out = np.zeros(u.shape, np.float32)
    for du, dv, wgt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
        uu, vv = u0 + du, v0 + dv
        ok = (uu >= 0) & (uu < g) & (vv >= 0) & (vv < g)
        vals = flat[rows, np.minimum(np.maximum(vv, 0), g - 1) * g + np.minimum(np.maximum(uu, 0), g - 1)]
        out += np.where(ok, vals, 0.0) * wgt
    return out


_GX, _GY = np.meshgrid(OFFSETS * MOVE, OFFSETS * MOVE)
_SIZE_X = np.array([f[0] for f in SIZES] + [1.0])[:, None]  # the last row: the wide view, on SIZES[0]
_SIZE_Y = np.array([f[1] for f in SIZES] + [1.0])[:, None]
_SPACING = np.array([MOVE] * len(SIZES) + [WIDE])[:, None]
_CELL_EDGES = np.linspace(-COLOUR_SPAN / 2, COLOUR_SPAN / 2, COLOUR_GRID + 1)
_CX0, _CY0 = np.meshgrid(_CELL_EDGES[:-1], _CELL_EDGES[:-1])
_CX1, _CY1 = np.meshgrid(_CELL_EDGES[1:], _CELL_EDGES[1:])
_HIST_EYE = np.eye(N_ACTIONS, dtype=np.float32)


def state(cues: FrameCues, box: np.ndarray, prev_box: np.ndarray, history: list[int], step: int) -> np.ndarray:
    """The Q-network's input for box `box` in a frame: see the module's docstring."""
    x, y, w, h = box
    bx, by = x + w / 2, y + h / 2
    sx, sy = cues.sides
    u = (bx - cues.centre[0] + _GX.ravel()[None, :] / MOVE * _SPACING * w) * (GRID / sx / _SIZE_X) + GRID / 2
    v = (by - cues.centre[1] + _GY.ravel()[None, :] / MOVE * _SPACING * h) * (GRID / sy / _SIZE_Y) + GRID / 2
    maps = np.concatenate([cues.responses, cues.responses[:1]])
    local = _bilinear(maps, u, v).ravel() / cues.norm
    pk = cues.peak
    peak = np.array([_clamp((pk[0] + pk[2] / 2 - bx) / w, -2, 2), _clamp((pk[1] + pk[3] / 2 - by) / h, -2, 2),
                     min(cues.psr, 20.0) / 10.0], np.float32)
    x0, y0, x1, y1 = _in_patch(cues, apply_actions(box))
    psx, psy = PATCH / sx, PATCH / sy
    bw, bh = w * psx, h * psy
    sx0, sy0 = x0[STOP], y0[STOP]
    ring_x0, ring_y0 = np.array([sx0 - bw * 0.25]), np.array([sy0 - bh * 0.25])
    means = _box_mean(cues.fg_integral, np.append(x0, ring_x0), np.append(y0, ring_y0),
                      np.append(x1, sx0 + bw * 1.25), np.append(y1, sy0 + bh * 1.25))
    inside, ring = means[:N_ACTIONS], means[N_ACTIONS]
    ring_only = (ring * 2.25 - inside[STOP]) / 1.25  # the ring around the box, without the box
    gx0 = (bx - cues.centre[0]) * psx + PATCH / 2
    gy0 = (by - cues.centre[1]) * psy + PATCH / 2
    n = cues.fg_integral.shape[0] - 1
    level = cues.fg_integral[n, n] / (n * n)
    grid = _box_mean(cues.fg_integral, (gx0 + _CX0 * bw).ravel(), (gy0 + _CY0 * bh).ravel(),
                     (gx0 + _CX1 * bw).ravel(), (gy0 + _CY1 * bh).ravel()) - level
    recent = history[-HISTORY:][::-1]
    return np.concatenate([
        local, peak, (inside - inside[STOP]) * 10.0, [inside[STOP], ring_only], grid * 2.0,
        [math.log(w / prev_box[2]) * 10, math.log(h / prev_box[3]) * 10],
        _HIST_EYE[recent].ravel(), [step / MAX_STEPS]]).astype(np.float32)


class NumpyQNet:
    """Inference of agent.qnet.RecurrentQNetwork from its weights, one step at a time."""

    def __init__(self, weights: dict[str, np.ndarray]) -> None:
        self.w_ih, self.w_hh = weights["lstm.weight_ih_l0"], weights["lstm.weight_hh_l0"]
        self.b = weights["lstm.bias_ih_l0"] + weights["lstm.bias_hh_l0"]
        self.w1, self.b1 = weights["head.0.weight"], weights["head.0.bias"]
        self.w2, self.b2 = weights["head.2.weight"], weights["head.2.bias"]
        self.n = self.w_hh.shape[1]

    def initial_state(self):
        return np.zeros(self.n, np.float32), np.zeros(self.n, np.float32)

    def step(self, obs: np.ndarray, hc):
        h, c = hc
        z = self.w_ih @ obs + self.w_hh @ h + self.b
        n = self.n
        i, f = 1 / (1 + np.exp(-z[:n])), 1 / (1 + np.exp(-z[n:2 * n]))
        g, o = np.tanh(z[2 * n:3 * n]), 1 / (1 + np.exp(-z[3 * n:]))
        c = f * c + i * g
        h = o * np.tanh(c)
        q = self.w2 @ np.maximum(self.w1 @ h + self.b1, 0) + self.b2
        return q, (h, c)


    def hidden(self, obs: np.ndarray) -> np.ndarray:
        """LSTM outputs (T, n) for one sequence of observations (T, S), from the initial state."""
        hc, out = self.initial_state(), []
        for o in obs:
            _, hc = self.step(o, hc)
            out.append(hc[0])
        return np.array(out)

    def adapt_head(self, h: np.ndarray, labels: np.ndarray, steps: int, lr: float) -> float:
        """Fine-tune Dense 32 -> Q on LSTM outputs `h` (N, n) to pick `labels` (cross-entropy, full-batch
        gradient descent); the LSTM stays as trained. Returns the final accuracy."""
        n = len(labels)
        onehot = np.eye(self.w2.shape[0], dtype=np.float32)[labels]
        for _ in range(steps):
            z = h @ self.w1.T + self.b1
            a = np.maximum(z, 0)
            q = a @ self.w2.T + self.b2
            p = np.exp(q - q.max(axis=1, keepdims=True))
            p /= p.sum(axis=1, keepdims=True)
            dq = (p - onehot) / n
            dw2, db2 = dq.T @ a, dq.sum(axis=0)
            dz = (dq @ self.w2) * (z > 0)
            dw1, db1 = dz.T @ h, dz.sum(axis=0)
            self.w2, self.b2 = self.w2 - lr * dw2, self.b2 - lr * db2
            self.w1, self.b1 = self.w1 - lr * dw1, self.b1 - lr * db1
        q = np.maximum(h @ self.w1.T + self.b1, 0) @ self.w2.T + self.b2
        return float((q.argmax(axis=1) == labels).mean())


def load_weights(path: Path = WEIGHTS) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no tracker weights; train them with `skytrack train-tracker`")
    with np.load(path) as z:
        return {k: z[k].astype(np.float32) for k in z.files}


class DqnTracker:
    """init/update tracker; in mode "policy", `policy(state, box) -> action` picks the actions.

    mode "dqn": the Q-network's greedy actions; "peak": no Q-network, where the merged cues peak at the
    filter's best scale (the ablation); "policy": actions from a callable (training)."""

    def __init__(self, weights: dict[str, np.ndarray] | None = None, mode: str = "dqn", policy=None,
                 name: str | None = None, adapt: bool = False, scale: bool = False, refine: bool = False) -> None:
        if mode == "dqn":
            self.weights = weights if weights is not None else load_weights()
        self.adapt, self.scale_filter = adapt, scale
        self.refiner = None
        if refine:
            from skytrack.agent import refiner

            self.refiner = refiner.load()
        self.mode, self.policy = mode, policy
        self.name = name or ("dqn" if mode == "dqn" else f"dqn-{mode}")
        self.steps_taken = 0

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.box = np.array(box, float)
        if self.box.shape != (4,) or not np.isfinite(self.box).all() or (self.box[2:] <= 0).any():
            raise ValueError(f"{self.name}: the first box must be 4 finite numbers x, y, w, h with w, h > 0, got {box}")
        self.box[2:] = np.maximum(self.box[2:], 2.0)
        self.refining = False  # whether the refiner reads the box reported in this sequence (its first-frame check)
        if self.refiner is not None:
            from skytrack.agent.refiner import check

            self.refiner_check, self.code0 = check(self.refiner, frame, self.box)
            self.refining = self.refiner_check >= self.refiner.check_iou
        self.app = Appearance(keep_shape=self.scale_filter)
        self.app.learn(frame, self.box, 1.0)
        self.scale = ScaleModel(self.box) if self.scale_filter else None
        if self.scale:
            self.scale.learn(frame, self.box, 1.0)
        self.history: list[int] = [STOP] * HISTORY
        if self.mode == "dqn":
            self.net = NumpyQNet(self.weights)  # a fresh copy: online adaptation changes it per sequence
            if self.adapt:
                self.adaptation_accuracy = self._adapt(frame, self.box)
            self.q_state = self.net.initial_state()
        self.lost_frames = 0
        self.lost = False
        self.out = self.box.copy()  # the last box returned
        self.mean_peak: float | None = None  # the filter's peak value while tracking (running mean)
        self.mean_colour: float | None = None  # the colour model's score of the box while tracking
        self.frame_shape = frame.shape[:2]

    def update(self, frame: np.ndarray, on_step=None, on_cues=None) -> tuple[Box, float]:
        """The next box and a confidence in [0, 1] (0: lost). Training hooks: `on_cues(cues, prev_box, history)`
        once the frame's cues are computed, `on_step(state, box, action)` at every action."""
        prev = self.box
        if self.lost:
            found = self._redetect(frame)
            if found is None:
                return tuple(float(v) for v in self.out), 0.0
            self.box = self.out = found
        cues = self.app.cues(frame, self.box)
        if on_cues:
            on_cues(cues, prev, list(self.history))
        box = cues.peak.copy()  # the cues' answer; the Q-network moves it (mode "peak": as it stands)
        if self.mode != "peak":
            for step in range(MAX_STEPS):
                obs = state(cues, box, prev, self.history, step)
                if self.mode == "dqn":
                    q, self.q_state = self.net.step(obs, self.q_state)
                    action = int(np.argmax(q))
                else:
                    action = self.policy(obs, box)
                if on_step:
                    on_step(obs, box, action)
                self.history.append(action)
                self.steps_taken += 1
                if action == STOP:
                    break
                box = apply_action(box, action)
            else:
                if on_step:
                    on_step(None, box, STOP)  # the step budget ran out: the box stands
        if self.scale:
            a, b = self.scale.factors_at(frame, box)  # the width and height, from the scale filter
            cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
            box[2:] *= (a, b)
            box[:2] = cx - box[2] / 2, cy - box[3] / 2
        box = out = self._bounded(box)
        if self.refining:
            # the box reported: the refiner's reading of the target's edges around the tracker's own box, from
            # which the tracker goes on (fed back, the refiner shrank the box onto a car's visible part under a
            # tree crown, and re-detection then searched for a car that small)
            from skytrack.agent.refiner import refine

            out = self._bounded(refine(self.refiner, frame, box, self.code0, REFINE_SHIFT, REFINE_SIZE))
        peak = cues.norm / self.mean_peak if self.mean_peak else 1.0
        self.lost = cues.psr < LOST_PSR or peak < LOST_PEAK
        self.lost_frames = 0
        if self.lost:  # the box stays where the target was last seen; re-detection searches from there
            return tuple(float(v) for v in self.out), 0.0
        colour = colour_score(cues, box)
        if self.mean_peak is None:
            self.mean_peak, self.mean_colour = cues.norm, colour
        else:
            self.mean_peak = (1 - PEAK_RATE) * self.mean_peak + PEAK_RATE * cues.norm
            self.mean_colour = (1 - PEAK_RATE) * self.mean_colour + PEAK_RATE * colour
        self.app.learn(frame, box, FILTER_RATE)
        if self.scale:
            self.scale.learn(frame, box, SCALE_RATE)
        self.box, self.out = box, out
        confidence = min((cues.psr - LOST_PSR) / (2 * FOUND_PSR), (peak - LOST_PEAK) / (1 - LOST_PEAK))
        return tuple(float(v) for v in out), _clamp(float(confidence), 0.0, 1.0)

    def _bounded(self, box: np.ndarray) -> np.ndarray:
        """The box at least 4 pixels and at most the frame in size, its aspect within MAX_ASPECT_CHANGE of the
        first box's, its centre in the frame."""
        box = box.copy()
        h, w = self.frame_shape
        box[2], box[3] = _clamp(box[2], 4.0, w), _clamp(box[3], 4.0, h)
        ref_aspect = self.app.ref[0] / self.app.ref[1]
        aspect = _clamp(box[2] / box[3], ref_aspect / MAX_ASPECT_CHANGE, ref_aspect * MAX_ASPECT_CHANGE)
        area = box[2] * box[3]
        cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
        box[2], box[3] = math.sqrt(area * aspect), math.sqrt(area / aspect)
        box[0], box[1] = cx - box[2] / 2, cy - box[3] / 2
        box[0] = _clamp(box[0], -box[2] / 2, w - box[2] / 2)
        box[1] = _clamp(box[1], -box[3] / 2, h - box[3] / 2)
        return box

    def _adapt(self, frame: np.ndarray, box: np.ndarray) -> float:
        """ADNet's online adaptation, on the first frame, where the box is known: views of it moved and
        scaled at random stand in for the next frame; from the filter's peak, moved and scaled at random, the
        expert's actions towards the known box label the states; the network's head learns them. This
        fits what the cues look like in this sequence (its colours, its texture), not in the simulator."""
        rng = np.random.default_rng(ADAPT_SEED)
        x, y, w, h = box
        cx, cy = x + w / 2, y + h / 2
        streams, labels = [], []
        for _ in range(ADAPT_VIEWS):
            f = math.exp(rng.normal(0, 0.04))
            dx, dy = rng.normal(0, 0.12, 2) * (w, h)
            m = np.array([[f, 0, (1 - f) * cx + dx], [0, f, (1 - f) * cy + dy]], np.float32)
            view = cv2.warpAffine(frame, m, (frame.shape[1], frame.shape[0]), borderMode=cv2.BORDER_REPLICATE)
            gt = np.array([cx + dx - w * f / 2, cy + dy - h * f / 2, w * f, h * f])
            cues = self.app.cues(view, box)
            for _ in range(ADAPT_STARTS):
                b = cues.peak.copy()
                g = math.exp(rng.normal(0, 0.05))
                b[:2] += rng.normal(0, 0.06, 2) * b[2:] + b[2:] * (1 - g) / 2
                b[2:] *= g
                hist, obs = [STOP] * HISTORY, []
                for step in range(MAX_STEPS):
                    obs.append(state(cues, b, box, hist, step))
                    a = expert_action(b, gt)
                    labels.append(a)
                    hist.append(a)
                    if a == STOP:
                        break
                    b = apply_action(b, a)
                streams.append(np.array(obs))
        hidden = np.concatenate([self.net.hidden(o) for o in streams])
        return self.net.adapt_head(hidden, np.array(labels), ADAPT_STEPS, ADAPT_LR)

    def _redetect(self, frame: np.ndarray) -> np.ndarray | None:
        """The target's box if the filter finds it, with a clear peak, at the last box or, once it has been
        lost for RING_FRAMES, in a window on a ring around it (the radius growing every RING_FRAMES lost
        frames); else None. An occluded target mostly reappears where it was hidden: searching further at
        once accepted look-alikes nearby while the target was still coming out from under a tree crown."""
        self.lost_frames += 1
        ring = min(SEARCH_RINGS, self.lost_frames // RING_FRAMES)
        step = _square_side(self.box) * 0.6 * ring
        best, best_score = None, -np.inf
        for k in range(1 if ring == 0 else 9):
            dx, dy = (0.0, 0.0) if k == 0 else (math.cos(k * math.pi / 4) * step, math.sin(k * math.pi / 4) * step)
            probe = self.box + np.array([dx, dy, 0.0, 0.0])
            c = self.app.cues(frame, probe, sizes=1)
            if c.psr < FOUND_PSR or (self.mean_peak and c.norm < FOUND_PEAK * self.mean_peak):
                continue
            if self.mean_colour and colour_score(c, c.peak) < FOUND_COLOUR * self.mean_colour:
                continue  # the filter's shape, but not the target's colours
            if c.norm > best_score:
                best, best_score = c, c.norm
        return None if best is None else best.peak
