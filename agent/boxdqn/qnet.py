"""Inference of the recurrent Q-network in NumPy, and the shipped weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from skytrack.agent import WEIGHTS_DIR

WEIGHTS = WEIGHTS_DIR / "tracker_dqn.npz"
PRETRAINED = WEIGHTS_DIR / "tracker_dqn_pretrained.npz"  # after supervised pretraining only (the ablation)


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
        i, f = 1 / (1 + np.exp(-z[:n])), 1 / (1 + np.exp(-z[n : 2 * n]))
        g, o = np.tanh(z[2 * n : 3 * n]), 1 / (1 + np.exp(-z[3 * n :]))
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
        how = "train-cf-tracker" if path.name.startswith("tracker_dqn") else "train-tracker"
        raise FileNotFoundError(f"{path}: no tracker weights; train them with `skytrack {how}`")
    with np.load(path) as z:
        return {k: z[k].astype(np.float32) for k in z.files}
