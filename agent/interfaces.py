"""What every tracking unit and every flight policy is to the rest of the project.

A tracker is got10k's: `init(image, box)` once, then `update(image)` per frame, with boxes (x, y, w, h) in
pixels and images BGR uint8 arrays; `update` also says how sure it is (0: lost). A flight policy turns the
tracker's box and the vehicle's telemetry into the velocity setpoint to stream. Both are chosen by name
from one registry each: `agent.trackers.TRACKERS`, `agent.policies.POLICIES`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Protocol

import numpy as np

from skytrack.agent.flight import Telemetry, VelocityCommand
from skytrack.agent.ground_plane import CameraView

Box = tuple[float, float, float, float]


class Tracker(ABC):
    """A single-object tracker (got10k's interface, plus a confidence)."""

    name: str

    @abstractmethod
    def init(self, image: np.ndarray, box: Box) -> None:
        """Start on `image` with the target at `box`."""

    @abstractmethod
    def update(self, image: np.ndarray) -> tuple[Box, float]:
        """The target's box in the next image and a confidence in [0, 1] (0: lost; the box is the last
        one)."""

    def see_camera(self, view: CameraView | None) -> None:  # noqa: B027 (most trackers read only frames)
        """Where the camera is and how it is turned for the next `update`'s image (None: not known). A tracker
        that can use the ground (agent.ground_plane) keeps it; the others read only the image."""


class Policy(Protocol):
    """A flight policy: what to command given the box (None when lost) and the telemetry."""

    def reset(self) -> None: ...

    def act(self, box: Box | None, confidence: float, telemetry: Telemetry) -> VelocityCommand: ...
