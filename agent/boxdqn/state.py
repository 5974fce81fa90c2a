"""The Q-network's input: what the cues say around the current box, and the recent actions."""

from __future__ import annotations

import math

import numpy as np

from skytrack.agent.boxdqn.actions import HISTORY, MAX_STEPS, MOVE, N_ACTIONS, STOP, apply_actions
from skytrack.agent.boxdqn.appearance import SIZES, FrameCues, in_patch
from skytrack.agent.boxdqn.colour import box_mean
from skytrack.agent.boxdqn.features import GRID, PATCH
from skytrack.agent.boxdqn.numeric import clamp

OFFSETS = np.array([-2, -1, 0, 1, 2], float)
WIDE = 0.25  # the wide view of the response: 5x5 samples this many box sizes apart
COLOUR_GRID = 6  # the colour model's target probability, averaged on 6x6 cells over the box grown 1.6 times
COLOUR_SPAN = 1.6
STATE_SIZE = len(SIZES) * 25 + 25 + 3 + N_ACTIONS + 2 + COLOUR_GRID**2 + 2 + HISTORY * N_ACTIONS + 1


def _bilinear(maps: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """maps (K, G, G) sampled at (row v[k], column u[k]) for each map k; u, v (K, N); outside: 0."""
    k, g = maps.shape[0], maps.shape[1]
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = u - u0, v - v0
    flat = maps.reshape(k, -1)
    rows = np.arange(k)[:, None]
    out = np.zeros(u.shape, np.float32)
    for du, dv, wgt in (
        (0, 0, (1 - fu) * (1 - fv)),
        (1, 0, fu * (1 - fv)),
        (0, 1, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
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


def state(
    cues: FrameCues, box: np.ndarray, prev_box: np.ndarray, history: list[int], step: int
) -> np.ndarray:
    """The Q-network's input for box `box` in a frame: see the module's docstring."""
    x, y, w, h = box
    bx, by = x + w / 2, y + h / 2
    sx, sy = cues.sides
    u = (bx - cues.centre[0] + _GX.ravel()[None, :] / MOVE * _SPACING * w) * (GRID / sx / _SIZE_X) + GRID / 2
    v = (by - cues.centre[1] + _GY.ravel()[None, :] / MOVE * _SPACING * h) * (GRID / sy / _SIZE_Y) + GRID / 2
    maps = np.concatenate([cues.responses, cues.responses[:1]])
    local = _bilinear(maps, u, v).ravel() / cues.norm
    pk = cues.peak
    peak = np.array(
        [
            clamp((pk[0] + pk[2] / 2 - bx) / w, -2, 2),
            clamp((pk[1] + pk[3] / 2 - by) / h, -2, 2),
            min(cues.psr, 20.0) / 10.0,
        ],
        np.float32,
    )
    x0, y0, x1, y1 = in_patch(cues, apply_actions(box))
    psx, psy = PATCH / sx, PATCH / sy
    bw, bh = w * psx, h * psy
    sx0, sy0 = x0[STOP], y0[STOP]
    ring_x0, ring_y0 = np.array([sx0 - bw * 0.25]), np.array([sy0 - bh * 0.25])
    means = box_mean(
        cues.fg_integral,
        np.append(x0, ring_x0),
        np.append(y0, ring_y0),
        np.append(x1, sx0 + bw * 1.25),
        np.append(y1, sy0 + bh * 1.25),
    )
    inside, ring = means[:N_ACTIONS], means[N_ACTIONS]
    ring_only = (ring * 2.25 - inside[STOP]) / 1.25  # the ring around the box, without the box
    gx0 = (bx - cues.centre[0]) * psx + PATCH / 2
    gy0 = (by - cues.centre[1]) * psy + PATCH / 2
    n = cues.fg_integral.shape[0] - 1
    level = cues.fg_integral[n, n] / (n * n)
    grid = (
        box_mean(
            cues.fg_integral,
            (gx0 + _CX0 * bw).ravel(),
            (gy0 + _CY0 * bh).ravel(),
            (gx0 + _CX1 * bw).ravel(),
            (gy0 + _CY1 * bh).ravel(),
        )
        - level
    )
    recent = history[-HISTORY:][::-1]
    return np.concatenate(
        [
            local,
            peak,
            (inside - inside[STOP]) * 10.0,
            [inside[STOP], ring_only],
            grid * 2.0,
            [math.log(w / prev_box[2]) * 10, math.log(h / prev_box[3]) * 10],
            _HIST_EYE[recent].ravel(),
            [step / MAX_STEPS],
        ]
    ).astype(np.float32)
