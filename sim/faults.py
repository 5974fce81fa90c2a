"""Failures injected on purpose, applied by the simulator as PX4's simulation applies MAV_CMD_INJECT_FAILURE.

The autopilot's command handler sets them (once SYS_FAILURE_EN allows it); the
vehicle honours them: a motor that is off gives no thrust whatever the
autopilot commands, and a battery that fails reads empty (PX4's battery
simulator: "battery empty"), which the autopilot's battery failsafe answers;
a GPS that fails has no fix, and the autopilot, without a global position,
lands (PX4's position-loss failsafe without RC).

The camera's frames fail too (`FrameFailure`), what a companion computer must survive: MAVLink's
FAILURE_UNIT has no camera, so skytrack takes unit CAMERA_UNIT (200, outside MAVLink's values) with
MAVLink's failure types: off (no frames), stuck (the last picture again and again), garbage (noise),
slow (one frame in four), delayed (half a second late) and intermittent (half of them, at random).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

MOTORS = 4
CAMERA_UNIT = 200  # skytrack's FAILURE_UNIT for the camera's frames (MAVLink's enum has none)
# MAVLink's FAILURE_TYPE values the camera honours
FRAME_OK, FRAME_OFF, FRAME_STUCK, FRAME_GARBAGE, FRAME_SLOW, FRAME_DELAYED, FRAME_INTERMITTENT = (
    0,
    1,
    2,
    3,
    5,
    6,
    7,
)
CAMERA_FAILURES = {
    FRAME_OK,
    FRAME_OFF,
    FRAME_STUCK,
    FRAME_GARBAGE,
    FRAME_SLOW,
    FRAME_DELAYED,
    FRAME_INTERMITTENT,
}
SLOW_EVERY = 4
DELAY_S = 0.5


@dataclass
class Faults:
    motors_off: int = 0
    """bit i set: motor i + 1 is stopped"""
    battery_empty: bool = False
    """the battery reads empty"""
    gps_off: bool = False
    """the GPS has no fix: no global position (the autopilot's position failsafe answers)"""
    camera: int = FRAME_OK
    """the camera's failure (a FAILURE_TYPE in CAMERA_FAILURES), applied by FrameFailure"""

    def motor_off(self, index: int) -> bool:
        return bool(self.motors_off >> index & 1)

    def set_motors(self, instance: int, off: bool) -> None:
        """Motor `instance` (1..MOTORS; 0: all of them) off or back on."""
        mask = (1 << MOTORS) - 1 if instance == 0 else 1 << (instance - 1)
        self.motors_off = self.motors_off | mask if off else self.motors_off & ~mask


@dataclass
class FrameFailure:
    """The camera's frames as a failed camera delivers them. `apply(frame)` takes the frame just rendered
    (a dataclass with an `image`: the SITL's CameraFrame) and returns the one to publish, or None for none
    this time. A stuck or garbage frame keeps the rendered frame's time, pose and truth."""

    faults: Faults
    rate_hz: float
    seed: int = 0
    _count: int = 0
    _stuck: Any = None
    _late: deque = field(default_factory=deque)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def apply(self, frame):
        kind = self.faults.camera
        self._count += 1
        if kind != FRAME_STUCK:
            self._stuck = None
        if kind != FRAME_DELAYED:
            self._late.clear()
        if kind == FRAME_OK:
            return frame
        if kind == FRAME_OFF:
            return None
        if kind == FRAME_STUCK:
            if self._stuck is None:
                self._stuck = frame.image
            return replace(frame, image=self._stuck)
        if kind == FRAME_GARBAGE:
            return replace(frame, image=self._rng.integers(0, 256, size=frame.image.shape, dtype=np.uint8))
        if kind == FRAME_SLOW:
            return frame if self._count % SLOW_EVERY == 0 else None
        if kind == FRAME_DELAYED:
            self._late.append(frame)
            if len(self._late) <= max(1, int(round(DELAY_S * self.rate_hz))):
                return None
            return self._late.popleft()
        if kind == FRAME_INTERMITTENT:
            return frame if self._rng.random() < 0.5 else None
        return frame
