"""The target's motion on the ground, and a box it left behind.

While the detector confirms the box (a target-like detection under it), the box's ground point
(agent.ground_plane) gives the target's ground velocity. When the detector stops confirming it and the box's
ground point has moved less far along that velocity than the car could have even braking as hard as a car
can (BRAKE, about 1 g), the box was left behind on the background, and the target is where it was heading:
the check moves the box there (dead reckoning, as a tracking-by-detection filter coasts a track through a
miss), for up to COAST_S seconds after the last confirmation. And a detection the check would move the box
to must lie where the target could have driven since (no faster than it was going, speeding up at most at
ACCEL) and not behind where braking as hard as it can would have left it: another car, parked or driving
elsewhere, is not taken for it.

Why: at dusk the Siamese box sticks to the road under a tree's crown as the car drives through it, and then
stays there, still on the ground, while the car drives on at up to 10 m/s out of the detector's reach and of
the frame (validation seed car-dusk-trees 231: the box's ground point stopped dead at 23 s with the car at
10 m/s, and stayed there for the last 37 s of the run). A box on a car that truly stops is not moved: the
rule reads only a box the detector no longer confirms, and a car that stops from a walking pace or brakes as
a car can moves as far as the box did. And once coasted, the box was moved by the check to a car parked
19 m past where the target could have been (seed 238, the same scenario), and with that refused, to a car
parked 4 m behind the target driving at 10 m/s; it followed that car from then on.
"""

from __future__ import annotations

import numpy as np

FRAME_RATE_HZ = 30.0  # the check counts frames: the simulator's camera rate (a camera at another rate would
# need the frames' times here; the live agent's real cameras send no pose, so their check has no track)
BRAKE = 9.8  # m/s^2: no car brakes harder than about 1 g
MARGIN_M = 1.5  # the box's ground point this much short of the least the car could have driven: left behind
MIN_SPEED = 3.0  # m/s: a slower target's box is not coasted (a walking pace, a car pulling up)
COAST_S = 3.0  # s after the last confirmation the box is still moved on
ACCEL = 5.0  # m/s^2: no car speeds up faster than this (a brisk one; the simulator's take 2.5)
REACH_MARGIN_M = 3.0  # what the ground points' noise may add to how far the target could have gone
VELOCITY_RATE = 0.5  # per confirmed look


class GroundTrack:
    """The target's ground point at the last confirmed look and its ground velocity (m/s)."""

    def __init__(self) -> None:
        self.point: np.ndarray | None = None
        self.frame = 0
        self.velocity: np.ndarray | None = None

    def confirm(self, point: np.ndarray | None, frame: int) -> None:
        """The detector confirms the box at `frame`, its ground point `point` (None: not on the ground)."""
        if point is None:
            self.point = self.velocity = None
            return
        if self.point is not None and frame > self.frame:
            seen = (point - self.point) * FRAME_RATE_HZ / (frame - self.frame)
            if self.velocity is None:
                self.velocity = seen
            else:
                self.velocity = self.velocity + VELOCITY_RATE * (seen - self.velocity)
        self.point, self.frame = np.asarray(point, float), frame

    def _bounds(self, frame: int):
        """(seconds since the last confirmation, speed, heading, the least the target can have driven along
        its heading since and the most it can have driven at all), or None without a track."""
        if self.point is None:
            return None
        dt = max(frame - self.frame, 0) / FRAME_RATE_HZ
        speed = float(np.linalg.norm(self.velocity)) if self.velocity is not None else 0.0
        heading = self.velocity / speed if speed > 0 else np.zeros(2)
        least = speed * dt - BRAKE * dt * dt / 2 if dt < speed / BRAKE else speed * speed / (2 * BRAKE)
        return dt, speed, heading, least, speed * dt + ACCEL * dt * dt / 2

    def left_behind(self, point: np.ndarray | None, frame: int) -> np.ndarray | None:
        """Where the target is heading, if the box (its ground point `point`, the detector not confirming it)
        was left behind; else None."""
        bounds = self._bounds(frame)
        if point is None or bounds is None:
            return None
        dt, speed, heading, least, _ = bounds
        if not 0 < dt <= COAST_S or speed < MIN_SPEED:
            return None
        if float(np.dot(point - self.point, heading)) >= least - MARGIN_M:
            return None
        return self.point + self.velocity * dt

    def could_reach(self, point: np.ndarray | None, frame: int) -> bool:
        """Whether the target could be at ground point `point` by `frame`: no further than it could have
        driven, and (driving at MIN_SPEED or more) not behind where braking as hard as a car can would have
        left it. Yes without a track or a point."""
        bounds = self._bounds(frame)
        if point is None or bounds is None:
            return True
        _, speed, heading, least, most = bounds
        moved = np.asarray(point) - self.point
        if float(np.linalg.norm(moved)) > most + REACH_MARGIN_M:
            return False
        return speed < MIN_SPEED or float(np.dot(moved, heading)) >= least - MARGIN_M
