"""The recurrent Q-network of the seed: LSTM (64) -> Dense (32, relu) -> one Q value per action."""

from __future__ import annotations

import torch
from torch import nn


class RecurrentQNetwork(nn.Module):
    def __init__(self, obs_size: int, n_actions: int, lstm_size: int = 64, dense_size: int = 32) -> None:
        super().__init__()
        self.lstm = nn.LSTM(obs_size, lstm_size, batch_first=True)
        self.head = nn.Sequential(
            nn.Linear(lstm_size, dense_size), nn.ReLU(), nn.Linear(dense_size, n_actions)
        )
        self.lstm_size = lstm_size

    def initial_state(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        z = torch.zeros(1, batch, self.lstm_size)
        return z, z.clone()

    def forward(self, obs: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None):
        """obs (batch, time, obs_size) -> Q (batch, time, n_actions) and the LSTM state after the last
        step."""
        out, state = self.lstm(obs, state)
        return self.head(out), state

    def step(self, obs: torch.Tensor, state, done: torch.Tensor):
        """One step for a batch of environments; the state is reset by multiplying with (1 - done)."""
        keep = (1.0 - done).view(1, -1, 1)
        h, c = state
        q, state = self.forward(obs.unsqueeze(1), (h * keep, c * keep))
        return q[:, 0], state
