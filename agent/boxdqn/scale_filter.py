"""DSST's scale filter, one per axis (the opt-in `dqn-scale` trackers)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from skytrack.agent.boxdqn.features import CELL, cell_features, crop
from skytrack.agent.boxdqn.numeric import vertex

SCALE_STEPS = 9  # the scale filter (ScaleModel): samples per axis, SCALE_STEP apart (+-31 %: at 10 frames a
SCALE_STEP = 1.07  # second sizes change fast; DSST's own 33 samples 1.02 apart covered too little here)
SCALE_AREA = 400  # each sample resized to a template of about this many pixels
SCALE_SIGMA = 1.0  # label width, in samples
SCALE_RATE = 0.025  # DSST's learning rate
SCALE_LAMBDA = 1e-2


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
        self.factors = SCALE_STEP**d
        self.label = np.conj(np.fft.fft(np.exp(-0.5 * d * d / SCALE_SIGMA**2)))[:, None]
        self.window = np.hanning(n + 2)[1:-1, None].astype(np.float32)
        self.num: np.ndarray | None = None
        self.den: np.ndarray | None = None
        # every sample is read from one crop of the box grown by the largest factor (base_size pixels),
        # through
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
        num, den = self.label * f, (f.real**2 + f.imag**2).sum(axis=2)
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
            off = 0.0 if k in (0, SCALE_STEPS - 1) else vertex(resp[k - 1], resp[k], resp[k + 1])
            out.append(SCALE_STEP ** (k + off - SCALE_STEPS // 2))
        return out[0], out[1]
