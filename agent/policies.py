"""The registry of flight policies (POLICIES): the PID image-based visual servo, the trained DQN, random
actions.

Each sees only what the deployed agent sees (the tracker's box and telemetry)
and is an `agent.interfaces.Policy`; the live agent, the demo, the closed-loop
evaluation and the CLI choose them by name here. Adding one is one entry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skytrack.agent import WEIGHTS_DIR
from skytrack.agent.flight import (
    MAX_XY,
    MAX_YAW_RATE,
    Box,
    FlightAction,
    ObservationBuilder,
    Telemetry,
    VelocityCommand,
    residual_offset,
    with_offset,
)
from skytrack.agent.interfaces import Policy


class PidVisualServo:
    """Image-based visual servo: yaw centres the box horizontally, forward speed vertically, altitude held.

    The forward loop has an integral term: following a car at a steady speed
    needs a steady forward velocity with the box centred. Near the standoff
    (gimbal 45 deg down, 20-25 m up) the box moves about 0.03-0.04 of the half
    image per metre of range, so k_fwd = 8 closes the range at ~0.3 /s and the
    integral (ki_fwd * 10 = 1.5 per second) adds a pole pair damped at about
    0.65. The earlier gains (9 / 2.5 / 0.6: damping ~0.3) swung the drone
    +-20 m behind a 2.5 m/s car with the live agent.

    When the tracker loses the target (an occlusion: a tree, a bridge) it
    coasts: it keeps the last forward speed and yaw rate for `coast_s`, as a
    constant-velocity prediction of where the target went, so that the target
    is in the frame when it reappears; then it holds and waits.
    """

    def __init__(
        self,
        width: int,
        height: int,
        altitude_m: float = 25.0,
        rate_hz: float = 30.0,
        k_yaw: float = 1.6,
        k_fwd: float = 8.0,
        ki_fwd: float = 0.15,
        kd_fwd: float = 0.3,
        k_alt: float = 0.6,
        coast_s: float = 3.0,
    ) -> None:
        self.width, self.height, self.altitude = width, height, altitude_m
        self.dt = 1.0 / rate_hz
        self.k_yaw, self.k_fwd, self.ki_fwd, self.kd_fwd, self.k_alt = k_yaw, k_fwd, ki_fwd, kd_fwd, k_alt
        self.coast_steps = int(round(coast_s * rate_hz))
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._last_t: float | None = None  # the previous frame's time, when telemetry carries one
        self._last_ey: float | None = None
        self._last = (0.0, 0.0)  # forward speed, yaw rate
        self._lost_steps = 0

    def act(self, box: Box | None, confidence: float, telemetry: Telemetry) -> VelocityCommand:
        # the step since the previous frame: the frames' own times when known (a live agent that falls behind
        # skips frames, and its integral and derivative must see the time that passed), else the nominal rate
        dt = self.dt
        if telemetry.time_s is not None:
            if self._last_t is not None and telemetry.time_s > self._last_t:
                dt = min(telemetry.time_s - self._last_t, 0.5)
            self._last_t = telemetry.time_s
        down = self.k_alt * (telemetry.altitude_m - self.altitude)
        if box is None or confidence <= 0.0:
            self._last_ey = None
            self._lost_steps += 1
            if self._lost_steps <= self.coast_steps:
                return VelocityCommand(self._last[0], 0.0, down, self._last[1])  # coast through the occlusion
            return VelocityCommand(0.0, 0.0, down, 0.0)  # lost: hold and wait for re-acquisition
        self._lost_steps = 0
        x, y, w, h = box
        ex = (x + w / 2 - self.width / 2) / (self.width / 2)
        ey = (y + h / 2 - self.height / 2) / (self.height / 2)
        # box above centre (ey < 0): the target is farther ahead than the optical axis meets the ground
        self._integral = max(-MAX_XY, min(MAX_XY, self._integral - self.ki_fwd * ey * dt * 10.0))
        d = 0.0 if self._last_ey is None else (ey - self._last_ey) / dt
        self._last_ey = ey
        forward = max(-MAX_XY, min(MAX_XY, -self.k_fwd * ey + self._integral - self.kd_fwd * d))
        yaw_rate = max(-MAX_YAW_RATE, min(MAX_YAW_RATE, self.k_yaw * ex))
        self._last = (forward, yaw_rate)
        return VelocityCommand(forward, 0.0, down, yaw_rate)


FLIGHT_WEIGHTS = WEIGHTS_DIR / "flight_dqn.pt"
RESIDUAL_WEIGHTS = WEIGHTS_DIR / "flight_dqn_residual.pt"  # trained with `skytrack train --base pid`
# The tracking unit the shipped flight weights were trained through: its boxes keep their aspect. Through
# `cf-dqn`, whose refiner's boxes follow a turning car's, the policy kept the car in view less (the six
# built-ins x 10 seeds: 95.8 % against 98.0 %; car-turns 89.0 %).
FLIGHT_TRACKER = "cf-dqn-norefine"
# What the PID flies through: the Siamese `dqn`, chosen on validation seeds (six hard scenarios x seeds
# 100-104, 60 s: 93.3 % in view against 81.2 % through cf-dqn) and confirmed on the protocol (all ten
# built-ins x seeds 0-19, 60 s: 93.4 % against 89.1 %, 21 runs below 90 % against 41). It still loses more
# cars under trees than cf-dqn, whose re-detection searches by colour (72.4 % against 95.9 % there).
# Checked by the acquisition detector since 2026-12-24 (`dqn-checked`, agent/detector_check.py), chosen on
# seeds 100-109 (car-dusk-trees, car-turns, look-alikes, under-trees: 95.3 -> 96.6 %, car-dusk-trees 90.7 ->
# 96.0 %) and confirmed on seeds 110-125 it never saw (40 runs: 90.0 -> 91.2 %; worst run -1.0 point).
# `dqn-followed` (it also follows the target's own detection through crossings) since 2026-12-25, decided
# against `dqn-checked` by a keep rule written before flying, on seeds never flown before: validation
# car-turns, look-alikes, car-sharp-turns, car-dusk-trees 170-179 (40 runs: 93.4 -> 93.6 %, no scenario worse
# by a point), held-out car-turns, look-alikes, car-dusk-trees 180-189 (30 runs: 94.3 -> 95.2 %); on the
# protocol, flown after the choice, 97.1 % either way (docs/tracking.md).
# `dqn-quick` (checking twice as often, searching near the box first) since 2026-12-25, decided against
# `dqn-followed` by a keep rule written before flying, on seeds never flown before: validation car-dusk-trees,
# under-trees, car-turns, look-alikes, car-gusts 210-229 (100 runs: 90.74 -> 92.92 %, paired +2.18, standard
# error 1.22, no scenario worse); on the protocol, flown after the choice, 97.09 -> 97.35 % (car-dusk-trees
# 88.2 -> 93.3 %, car-turns 95.7 -> 93.3 %).
# `dqn-ground` (the check follows the target on the ground, from the camera's pose) since 2026-12-25, decided
# against `dqn-quick` by a keep rule written before flying, on seeds never flown before: car-dusk-trees,
# under-trees, car-turns, look-alikes, car-gusts 250-269 (100 runs: 89.76 -> 93.55 %, paired +3.78, standard
# error 1.41, no scenario worse by more than 2 points); the protocol, flown after it: docs/tracking.md.
FLIGHT_DEFAULT_TRACKER = "dqn-ground"


def require_weights(path: Path) -> Path:
    """`path` if it is a file; else a ValueError that says how to make it."""
    if not Path(path).is_file():
        raise ValueError(f"{path}: no flight weights (train them with `skytrack train`)")
    return Path(path)


class DqnPolicy:
    """The trained recurrent Q-network flying the seed's discrete velocity changes, greedily, within an
    altitude band; with `base="pid"`, its changes step an offset to the PID visual servo's command instead
    (a residual policy: agent.flight.residual_offset), as it was trained (`skytrack train --base pid`).

    It sees what it saw in training: the tracker's box and confidence with their
    history, telemetry and the velocity it commands (agent.flight.ObservationBuilder).
    Its actions also steer the vertical speed, and with the target lost for long it
    can keep a descent going (car-gusts seed 13, 60 s: from 25 m into the ground
    in 45 s). So outside `altitude_m` +- ALTITUDE_BAND_M the vertical command is
    held back to the band's edge, as the command it then sees in its observation.
    """

    def __init__(
        self,
        width: int,
        height: int,
        weights: Path = FLIGHT_WEIGHTS,
        altitude_m: float = 25.0,
        base: str | None = None,
    ) -> None:
        import torch

        from skytrack.agent.qnet import RecurrentQNetwork

        require_weights(weights)
        self.net = RecurrentQNetwork(ObservationBuilder.SIZE, len(FlightAction))
        self.net.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        self.net.eval()
        self._obs = ObservationBuilder(width, height)
        self.band = (altitude_m - ALTITUDE_BAND_M, altitude_m + ALTITUDE_BAND_M)
        if base not in (None, "pid"):
            raise ValueError(f"unknown base controller {base!r}; known: pid")
        self.base = PidVisualServo(width, height, altitude_m) if base == "pid" else None
        self.reset()

    def reset(self) -> None:
        self._obs.reset()
        self._state = self.net.initial_state(1)
        self.command = VelocityCommand()
        self.offset = VelocityCommand()
        if self.base is not None:
            self.base.reset()

    def act(self, box: Box | None, confidence: float, telemetry: Telemetry) -> VelocityCommand:
        import torch

        steered = self.command if self.base is None else self.offset  # what its actions step
        obs = self._obs(box if confidence > 0 else None, confidence, telemetry, steered)
        with torch.no_grad():
            q, self._state = self.net.step(torch.from_numpy(obs)[None], self._state, torch.zeros(1))
        action = int(q.argmax(1))
        if self.base is None:
            command = self.command.apply(action)
        else:
            base = self.base.act(box, confidence, telemetry)
            self.offset = residual_offset(self.offset, action, tracking=box is not None and confidence > 0)
            command = with_offset(base, self.offset)
        self.command = within_band(command, telemetry.altitude_m, self.band)
        return self.command


ALTITUDE_BAND_M = 5.0  # how far from its altitude a policy that steers its own vertical speed may go
BAND_K = 0.6  # outside the band: at most this vertical speed per metre beyond its edge, towards it (m/s/m)


def within_band(command: VelocityCommand, altitude_m: float, band: tuple[float, float]) -> VelocityCommand:
    """`command` with its vertical speed no further out of `band` (low, high metres): below it, no descent
    and a climb of BAND_K per metre short; above it, the same the other way."""
    low, high = band
    down = command.down
    if altitude_m < low:
        down = min(down, BAND_K * (altitude_m - low))
    elif altitude_m > high:
        down = max(down, BAND_K * (altitude_m - high))
    else:
        return command
    return VelocityCommand(command.forward, command.right, down, command.yaw_rate).clipped()


class RandomPolicy:
    """Uniformly random discrete velocity changes (a floor for the learned policy)."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.command = VelocityCommand()

    def action(self) -> int:
        return int(self.rng.integers(len(FlightAction)))

    def act(self, box: Box | None, confidence: float, telemetry: Telemetry) -> VelocityCommand:
        self.command = self.command.apply(self.action())
        return self.command


@dataclass(frozen=True)
class PolicyEntry:
    """One flight policy: how to build it for a camera of width x height flying at altitude_m, where it flies
    best (altitude_m), which tracking unit it flies through unless told otherwise, and what it needs."""

    build: Callable[..., Policy]  # (width, height, altitude_m, seed, weights) -> Policy
    about: str
    altitude_m: float = 25.0
    tracker: str = FLIGHT_DEFAULT_TRACKER
    weights: Path | None = None  # a file it loads: checked before any flight (require_weights)
    live: bool = True  # the live agent may fly it (random is for evaluation only)


POLICIES: dict[str, PolicyEntry] = {
    "pid": PolicyEntry(
        lambda w, h, altitude_m, seed=0, weights=None: PidVisualServo(w, h, altitude_m),
        "the tuned PID visual servo",
        altitude_m=20.0,
    ),
    "dqn": PolicyEntry(
        lambda w, h, altitude_m, seed=0, weights=None: DqnPolicy(w, h, weights or FLIGHT_WEIGHTS, altitude_m),
        "the trained recurrent DQN (it holds the 25 m it was trained at)",
        altitude_m=25.0,
        tracker=FLIGHT_TRACKER,
        weights=FLIGHT_WEIGHTS,
    ),
    "dqn-residual": PolicyEntry(
        lambda w, h, altitude_m, seed=0, weights=None: DqnPolicy(
            w, h, weights or RESIDUAL_WEIGHTS, altitude_m, base="pid"
        ),
        "the trained recurrent DQN adding its offset to the PID visual servo's command (a residual policy)",
        altitude_m=25.0,
        weights=RESIDUAL_WEIGHTS,
    ),
    "random": PolicyEntry(
        lambda w, h, altitude_m, seed=0, weights=None: RandomPolicy(seed),
        "uniformly random velocity changes (a floor; evaluation only)",
        live=False,
    ),
}


def policy_entry(name: str) -> PolicyEntry:
    """The registry's entry, or a ValueError naming the known policies."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
    return POLICIES[name]


def default_tracker(policy: str) -> str:
    """The tracking unit a flight policy flies through unless told otherwise."""
    return policy_entry(policy).tracker
