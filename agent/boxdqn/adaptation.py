"""ADNet's online adaptation on the first frame (the opt-in `dqn-adapt` tracker)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from skytrack.agent.boxdqn.actions import HISTORY, MAX_STEPS, STOP, apply_action, expert_action
from skytrack.agent.boxdqn.appearance import Appearance
from skytrack.agent.boxdqn.qnet import NumpyQNet
from skytrack.agent.boxdqn.state import state

ADAPT_VIEWS, ADAPT_STARTS, ADAPT_STEPS, ADAPT_LR, ADAPT_SEED = 8, 6, 40, 0.2, 0  # online adaptation at init


def adapt(net: NumpyQNet, app: Appearance, frame: np.ndarray, box: np.ndarray) -> float:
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
        cues = app.cues(view, box)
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
    hidden = np.concatenate([net.hidden(o) for o in streams])
    return net.adapt_head(hidden, np.array(labels), ADAPT_STEPS, ADAPT_LR)
