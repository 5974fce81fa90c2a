"""Replay memory of sequences, for a recurrent Q-network.

Each environment writes its own ring buffer, so a stored stream is one
environment's consecutive steps. A sample is a batch of windows of `seq_len`
steps; the network replays each window from a zero LSTM state, and steps
after an episode ends inside a window are masked out of the loss.
"""

from __future__ import annotations

import numpy as np


class SequenceReplayMemory:
    def __init__(self, capacity: int, obs_size: int, seq_len: int, n_streams: int = 1, seed: int = 0) -> None:
        per = capacity // n_streams
        if per < seq_len + 1:
            raise ValueError(
                f"capacity {capacity} over {n_streams} streams must exceed the sequence length {seq_len}"
            )
        self.per, self.seq_len, self.n_streams = per, seq_len, n_streams
        shape = (n_streams, per)
        self.obs = np.zeros((*shape, obs_size), np.float32)
        self.next_obs = np.zeros((*shape, obs_size), np.float32)
        self.actions = np.zeros(shape, np.int64)
        self.rewards = np.zeros(shape, np.float32)
        self.dones = np.zeros(shape, np.float32)  # the episode ended after this step
        self.terminals = np.zeros(shape, np.float32)  # ... and nothing follows it (terminated, not truncated)
        self.labels = np.full(shape, -1, np.int64)  # an expert's action for the state, where one is known
        self.pos = np.zeros(n_streams, np.int64)
        self.count = np.zeros(n_streams, np.int64)
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return int(self.count.sum())

    @property
    def nbytes(self) -> int:
        return sum(
            a.nbytes
            for a in (
                self.obs,
                self.next_obs,
                self.actions,
                self.rewards,
                self.dones,
                self.terminals,
                self.labels,
            )
        )

    def add(
        self,
        stream: int,
        obs,
        action: int,
        reward: float,
        next_obs,
        done: bool,
        terminal: bool,
        label: int = -1,
    ) -> None:
        i = self.pos[stream]
        self.labels[stream, i] = label
        self.obs[stream, i], self.next_obs[stream, i] = obs, next_obs
        self.actions[stream, i] = action
        self.rewards[stream, i] = np.clip(reward, -1.0, 1.0)  # the seed's clipped rewards
        self.dones[stream, i], self.terminals[stream, i] = float(done), float(terminal)
        self.pos[stream] = (i + 1) % self.per
        self.count[stream] = min(self.per, self.count[stream] + 1)

    _ARRAYS = ("obs", "next_obs", "actions", "rewards", "dones", "terminals", "labels", "pos", "count")

    def state_dict(self) -> dict:
        """Everything needed to continue from here (a checkpoint's replay memory)."""
        return {**{k: getattr(self, k) for k in self._ARRAYS}, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        for k in self._ARRAYS:
            have, got = getattr(self, k), np.asarray(state[k])
            if have.shape != got.shape:
                raise ValueError(
                    f"replay memory {k}: shape {got.shape} does not fit this memory's {have.shape}"
                )
            setattr(self, k, got.astype(have.dtype, copy=True))
        self.rng.bit_generator.state = state["rng"]

    def sample(self, batch: int) -> dict[str, np.ndarray]:
        """Windows of seq_len steps; `mask` is 0 for steps after an episode ended within the window."""
        L = self.seq_len
        ready = np.nonzero(self.count >= L + 1)[0]
        if len(ready) == 0:
            raise ValueError(f"no stream holds more than {L} steps yet")
        streams = self.rng.choice(ready, batch)
        idx = np.empty((batch, L), np.int64)
        for b, s in enumerate(streams):
            n, head = self.count[s], self.pos[s]
            oldest = head if n == self.per else 0
            start = (oldest + int(self.rng.integers(0, n - L + 1))) % self.per  # never across the write head
            idx[b] = (start + np.arange(L)) % self.per
        rows = streams[:, None]
        dones = self.dones[rows, idx]
        ended = (
            np.cumsum(np.concatenate([np.zeros((batch, 1), np.float32), dones[:, :-1]], axis=1), axis=1) > 0
        )
        return {
            "obs": self.obs[rows, idx],
            "next_obs": self.next_obs[rows, idx],
            "actions": self.actions[rows, idx],
            "rewards": self.rewards[rows, idx],
            "terminals": self.terminals[rows, idx],
            "labels": self.labels[rows, idx],
            "mask": (~ended).astype(np.float32),
        }
