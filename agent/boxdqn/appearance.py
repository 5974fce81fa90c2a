"""The online appearance models: the correlation filter (DSST's closed form, target cells only) and the
colour model, and the cues they give for one frame (FrameCues)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from skytrack.agent.boxdqn.colour import COLOUR_BITS, box_mean, colour_index, colour_response
from skytrack.agent.boxdqn.features import GRID, PATCH, crop, features, square_side
from skytrack.agent.boxdqn.numeric import vertex

Q = 1.04
SIZES = ((1.0, 1.0), (Q, Q), (1 / Q, 1 / Q))  # (width, height) factors searched per frame
SCALE_PENALTY = 0.98  # a new size's peak must beat the present size's by this factor (SiamFC's penalty):
#                       without it, the box of a car turning at a crossing grew over the road
LAMBDA = 1e-2
COLOUR_RATE = 0.04
COLOUR_MERGE = (
    0.3  # the position: this much of the colour model's response, the rest the filter's (Staple's merge)
)
SIGMA = 0.1  # label width, fraction of the target's size in cells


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


def _subpixel(r: np.ndarray, i: int, j: int) -> tuple[float, float]:
    n = r.shape[0]
    dy = vertex(r[(i - 1) % n, j], r[i, j], r[(i + 1) % n, j])
    dx = vertex(r[i, (j - 1) % n], r[i, j], r[i, (j + 1) % n])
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

    responses: (
        np.ndarray
    )  # the filter's (len(SIZES), GRID, GRID), shifted: zero displacement at (GRID/2, GRID/2)
    centre: tuple[float, float]  # window centre, frame pixels
    sides: tuple[float, float]  # window width and height at SIZES[0], frame pixels
    peak: np.ndarray  # the box (x, y, w, h) at the best size, where filter and colour model merged peak
    psr: float  # of the filter's best response
    fg_integral: (
        np.ndarray
    )  # integral image of the colour model's target probability over the SIZES[0] window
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
        self.filter: np.ndarray | None = (
            None  # conj(num) / (den + LAMBDA), shifted: what a window is correlated with
        )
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
            side = square_side(box)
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
        self._learn_colour(
            patch, box[2:] * PATCH / np.array(self.window(box)), 1.0 if rate >= 1.0 else COLOUR_RATE
        )

    def _learn_colour(self, patch: np.ndarray, size: np.ndarray, rate: float) -> None:
        idx = colour_index(patch)
        w, h = size  # the box, in the patch
        x0, y0 = int(round(PATCH / 2 - w / 2)), int(round(PATCH / 2 - h / 2))
        x1, y1 = int(round(PATCH / 2 + w / 2)), int(round(PATCH / 2 + h / 2))
        inside = np.zeros((PATCH, PATCH), bool)
        inside[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = True
        n = 1 << (3 * COLOUR_BITS)
        fg = np.bincount(idx[inside], minlength=n).astype(np.float32)
        bg = np.bincount(idx[~inside], minlength=n).astype(np.float32)
        fg /= max(fg.sum(), 1.0)
        bg /= max(bg.sum(), 1.0)
        self.fg = (1 - rate) * self.fg / max(self.fg.sum(), 1e-9) + rate * fg
        self.bg = (1 - rate) * self.bg / max(self.bg.sum(), 1e-9) + rate * bg

    def cues(self, frame: np.ndarray, box: np.ndarray, sizes: int = len(SIZES)) -> FrameCues:
        """The filter's responses for the first `sizes` of SIZES around the box, its best peak, the
        colour map."""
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
        integral = cv2.integral(prob[colour_index(colour_patch)].astype(np.float64))
        cue_psr = psr(resp[best_k], *best_ij)
        # the position, as in Staple: the best size's filter response merged with the colour model's
        fused = (1 - COLOUR_MERGE) * resp[best_k] + COLOUR_MERGE * colour_response(
            integral, fx, fy, w / sx, h / sy
        )
        i, j = _subpixel(fused, *np.unravel_index(int(fused.argmax()), fused.shape))
        px, py = cx + (j - GRID / 2) * sx * fx / GRID, cy + (i - GRID / 2) * sy * fy / GRID
        return FrameCues(
            resp,
            (cx, cy),
            (sx, sy),
            np.array([px - w / 2, py - h / 2, w, h]),
            cue_psr,
            integral,
            max(best, 1e-6),
        )


def in_patch(cues: FrameCues, boxes: np.ndarray) -> tuple[np.ndarray, ...]:
    """Corners x0, y0, x1, y1 of boxes (N, 4) in frame pixels, in the pixels of the cues' colour patch."""
    psx, psy = PATCH / cues.sides[0], PATCH / cues.sides[1]
    x0 = (boxes[:, 0] - cues.centre[0]) * psx + PATCH / 2
    y0 = (boxes[:, 1] - cues.centre[1]) * psy + PATCH / 2
    return x0, y0, x0 + boxes[:, 2] * psx, y0 + boxes[:, 3] * psy


def colour_score(cues: FrameCues, box: np.ndarray) -> float:
    """The colour model's mean target probability inside `box` (frame pixels), within the cues' window."""
    return float(box_mean(cues.fg_integral, *in_patch(cues, np.asarray(box)[None]))[0])
