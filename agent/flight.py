"""The flight agent's observation, actions and reward: pure functions shared by the live
agent and the training environment.

Observation (what a companion computer knows, never the ground truth): the
tracking unit's box and confidence and their recent history, the vehicle's
velocity, altitude and attitude from telemetry, and the velocity it is
commanding. Actions are the seed's discrete velocity changes. The reward is
the seed's scaled sum of centre distance, IoU with a desired box and an
"imaginary box" around the frame centre, clipped to [-1, 1].
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

Box = tuple[float, float, float, float]

VEL_STEP = 0.25  # m/s per action, as in the seed
YAW_RATE_STEP = math.radians(10.0)
MAX_XY = 12.0
MAX_Z = 2.0
MAX_YAW_RATE = math.radians(60.0)
HISTORY = 4
OBS_LIMIT = 10.0  # every observation value is normalised; this bounds a box far outside the frame


class FlightAction(IntEnum):
    HOLD = 0
    FORWARD = 1  # +x body (m/s)
    BACK = 2
    RIGHT = 3  # +y body
    LEFT = 4
    DOWN = 5  # +z
    UP = 6
    YAW_RIGHT = 7
    YAW_LEFT = 8


N_FLIGHT_ACTIONS = len(FlightAction)
_DELTAS = {  # forward, right, down (m/s), yaw rate (rad/s) added by each action
    FlightAction.HOLD: (0.0, 0.0, 0.0, 0.0),
    FlightAction.FORWARD: (VEL_STEP, 0.0, 0.0, 0.0),
    FlightAction.BACK: (-VEL_STEP, 0.0, 0.0, 0.0),
    FlightAction.RIGHT: (0.0, VEL_STEP, 0.0, 0.0),
    FlightAction.LEFT: (0.0, -VEL_STEP, 0.0, 0.0),
    FlightAction.DOWN: (0.0, 0.0, VEL_STEP, 0.0),
    FlightAction.UP: (0.0, 0.0, -VEL_STEP, 0.0),
    FlightAction.YAW_RIGHT: (0.0, 0.0, 0.0, YAW_RATE_STEP),
    FlightAction.YAW_LEFT: (0.0, 0.0, 0.0, -YAW_RATE_STEP),
}


@dataclass
class VelocityCommand:
    """Body-frame velocity (forward, right, down, m/s) and yaw rate (rad/s) the agent streams."""

    forward: float = 0.0
    right: float = 0.0
    down: float = 0.0
    yaw_rate: float = 0.0

    def apply(self, action: int) -> VelocityCommand:
        df, dr, dd, dy = _DELTAS[FlightAction(action)]
        return VelocityCommand(
            self.forward + df, self.right + dr, self.down + dd, self.yaw_rate + dy
        ).clipped()

    def clipped(self) -> VelocityCommand:
        """This command within the limits the actions can reach."""
        clip = lambda v, m: max(-m, min(m, v))  # noqa: E731
        return VelocityCommand(
            clip(self.forward, MAX_XY),
            clip(self.right, MAX_XY),
            clip(self.down, MAX_Z),
            clip(self.yaw_rate, MAX_YAW_RATE),
        )

    def as_array(self) -> np.ndarray:
        return np.array(
            [self.forward / MAX_XY, self.right / MAX_XY, self.down / MAX_Z, self.yaw_rate / MAX_YAW_RATE],
            np.float32,
        )


# A residual policy's own part (`residual_offset`): the seed's actions step an offset added to a base
# controller's command (the PID visual servo), bounded and leaking back to zero: holding flies the base
RESIDUAL_MAX = (3.0, 3.0, 0.5, math.radians(30.0))  # forward, right, down (m/s), yaw rate (rad/s)
RESIDUAL_LEAK = 0.97  # per frame: an offset left alone halves in about 0.8 s at 30 frames/s


def residual_offset(offset: VelocityCommand, action: int, tracking: bool = True) -> VelocityCommand:
    """The offset after one action: stepped as a command is, bounded by RESIDUAL_MAX, then leaked. While the
    tracker reports the target lost (`tracking` false) it is zero whatever the action: the base controller's
    own coasting flies an occlusion (offsets kept from before it flew past cars hidden under trees)."""
    if not tracking:
        return VelocityCommand()
    stepped = offset.apply(action)
    values = (stepped.forward, stepped.right, stepped.down, stepped.yaw_rate)
    return VelocityCommand(
        *(RESIDUAL_LEAK * max(-m, min(m, v)) for v, m in zip(values, RESIDUAL_MAX, strict=True))
    )


def with_offset(base: VelocityCommand, offset: VelocityCommand) -> VelocityCommand:
    """The command flown: the base controller's plus the residual offset, within the command limits."""
    return VelocityCommand(
        base.forward + offset.forward,
        base.right + offset.right,
        base.down + offset.down,
        base.yaw_rate + offset.yaw_rate,
    ).clipped()


def minus(a: VelocityCommand, b: VelocityCommand) -> VelocityCommand:
    """a - b, component by component (what a residual would have to add to `b` to fly `a`)."""
    return VelocityCommand(a.forward - b.forward, a.right - b.right, a.down - b.down, a.yaw_rate - b.yaw_rate)


def expert_action(command: VelocityCommand, wanted: VelocityCommand) -> int:
    """The discrete action that takes `command` most of the way towards a demonstrator's `wanted` one (in
    steps of each action's size); HOLD when every component is within half a step."""
    w = wanted.clipped()
    steps = (
        (w.forward - command.forward) / VEL_STEP,
        (w.right - command.right) / VEL_STEP,
        (w.down - command.down) / VEL_STEP,
        (w.yaw_rate - command.yaw_rate) / YAW_RATE_STEP,
    )
    k = max(range(4), key=lambda i: abs(steps[i]))
    if abs(steps[k]) < 0.5:
        return int(FlightAction.HOLD)
    up, down = (
        (FlightAction.FORWARD, FlightAction.BACK),
        (FlightAction.RIGHT, FlightAction.LEFT),
        (FlightAction.DOWN, FlightAction.UP),
        (FlightAction.YAW_RIGHT, FlightAction.YAW_LEFT),
    )[k]
    return int(up if steps[k] > 0 else down)


@dataclass(frozen=True)
class Telemetry:
    """What MAVLink telemetry says about the vehicle (LOCAL_POSITION_NED, ATTITUDE)."""

    velocity_ned: tuple[float, float, float]
    altitude_m: float
    roll: float
    pitch: float
    yaw: float
    yaw_rate: float
    time_s: float | None = None  # when the frame the box comes from was taken (sim or camera time), if known


def box_features(box: Box | None, confidence: float, width: int, height: int) -> np.ndarray:
    """Centre offset from the frame centre (-1..1), size (fraction of the frame), confidence, lost flag."""
    if box is None or confidence <= 0.0:
        return np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0], np.float32)
    x, y, w, h = box
    cx = (x + w / 2 - width / 2) / (width / 2)
    cy = (y + h / 2 - height / 2) / (height / 2)
    return np.array([cx, cy, w / width, h / height, min(1.0, confidence), 0.0], np.float32)


@dataclass
class ObservationBuilder:
    """Keeps the box history and builds the observation vector each step."""

    width: int
    height: int
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY))

    SIZE = 6 * HISTORY + 6 + 4

    def reset(self) -> None:
        self.history.clear()

    def __call__(
        self, box: Box | None, confidence: float, telemetry: Telemetry, command: VelocityCommand
    ) -> np.ndarray:
        self.history.append(box_features(box, confidence, self.width, self.height))
        while len(self.history) < HISTORY:
            self.history.appendleft(self.history[0])
        c, s = math.cos(telemetry.yaw), math.sin(telemetry.yaw)
        vn, ve, vd = telemetry.velocity_ned
        body = (c * vn + s * ve, -s * vn + c * ve, vd)
        tel = np.array(
            [
                body[0] / MAX_XY,
                body[1] / MAX_XY,
                body[2] / MAX_Z,
                telemetry.altitude_m / 50.0,
                telemetry.roll,
                telemetry.pitch,
            ],
            np.float32,
        )
        # newest first, so the first six values are always the current box
        obs = np.concatenate([*reversed(self.history), tel, command.as_array()]).astype(np.float32)
        return np.clip(obs, -OBS_LIMIT, OBS_LIMIT)


@dataclass(frozen=True)
class RewardConfig:
    """The seed's reward: weights of its three terms and the boxes they refer to."""

    w_centre: float = 0.5
    w_iou: float = 0.3
    w_inside: float = 0.2
    desired_size: tuple[float, float] = (0.12, 0.16)  # desired box, fraction of frame width and height
    imaginary_box: tuple[float, float] = (0.3, 0.3)  # threshold width and height around the centre
    lost_penalty: float = -1.0


def reward(box: Box | None, width: int, height: int, cfg: RewardConfig = RewardConfig()) -> float:
    """Scaled sum of centre closeness, IoU with the desired centred box, and being inside the imaginary
    box."""
    if box is None:
        return cfg.lost_penalty
    x, y, w, h = box
    cx, cy = x + w / 2, y + h / 2
    dist = math.hypot((cx - width / 2) / (width / 2), (cy - height / 2) / (height / 2)) / math.sqrt(2)
    dw, dh = cfg.desired_size[0] * width, cfg.desired_size[1] * height
    desired = (width / 2 - dw / 2, height / 2 - dh / 2, dw, dh)
    iw = max(0.0, min(x + w, desired[0] + dw) - max(x, desired[0]))
    ih = max(0.0, min(y + h, desired[1] + dh) - max(y, desired[1]))
    inter = iw * ih
    iou = inter / (w * h + dw * dh - inter) if w * h + dw * dh - inter > 0 else 0.0
    tw, th = cfg.imaginary_box[0] * width, cfg.imaginary_box[1] * height
    inside = 1.0 if abs(cx - width / 2) <= tw / 2 and abs(cy - height / 2) <= th / 2 else 0.0
    r = cfg.w_centre * (1.0 - 2.0 * dist) + cfg.w_iou * iou + cfg.w_inside * (2.0 * inside - 1.0)
    return max(-1.0, min(1.0, r))
