"""Sensor calibration as PX4's commander runs it (MAV_CMD_PREFLIGHT_CALIBRATION), simulated.

The simulated sensors need no calibration; what a ground station sees is PX4's: the command is ACCEPTED
while disarmed, then STATUSTEXTs in PX4's calibration protocol (src/modules/commander/
calibration_messages.h), which QGroundControl's setup pages and MAVSDK's calibration plugin parse:
"[cal] calibration started: 2 gyro", "[cal] progress <N>", "[cal] calibration done: gyro". The
accelerometer and the magnetometer want the vehicle on each of its six sides in turn; the simulation
stands in for the person turning it ("[cal] down orientation detected", "[cal] down side done, rotate to
a different side"), one side a second of sim time. A PREFLIGHT_CALIBRATION with every parameter 0
cancels ("[cal] calibration cancelled")."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

SIDES = ("down", "up", "left", "right", "front", "back")
PROGRESS_STEP_US = 200_000  # a progress message every 0.2 s of sim time


@dataclass(frozen=True, slots=True)
class CalibrationKind:
    name: str  # as PX4 names it in its messages
    seconds: float  # how long a sensor (or each side) takes
    sides: bool  # whether the vehicle must be put on each side


GYRO = CalibrationKind("gyro", 2.0, False)
MAG = CalibrationKind("mag", 1.0, True)
BARO = CalibrationKind("baro", 1.0, False)
ACCEL = CalibrationKind("accel", 1.0, True)
LEVEL = CalibrationKind("level", 2.0, False)


def kind_of(p: tuple[float, ...]) -> CalibrationKind | None:
    """The calibration PREFLIGHT_CALIBRATION's parameters ask for, as PX4's commander reads them
    (param1 gyro, param2 mag, param3 ground pressure, param5 1 accel / 2 level horizon); None if none
    of those (RC, ESC, airspeed and the rest are not simulated)."""
    if p[0] == 1:
        return GYRO
    if p[1] == 1:
        return MAG
    if p[2] == 1:
        return BARO
    if p[4] == 1:
        return ACCEL
    if p[4] == 2:
        return LEVEL
    return None


def is_cancel(p: tuple[float, ...]) -> bool:
    return all(v == 0 for v in p)


def _script(kind: CalibrationKind) -> Iterator[tuple[int, str]]:
    """(sim microseconds after the start, STATUSTEXT) pairs, in order."""
    yield 0, f"[cal] calibration started: 2 {kind.name}"
    t = 0
    parts = SIDES if kind.sides else ("",)
    steps = max(1, int(kind.seconds * 1e6 / PROGRESS_STEP_US))
    for i, side in enumerate(parts):
        if side:
            pending = " ".join(s for s in SIDES[i:])
            yield t, f"[cal] pending: {pending}"
            yield t, f"[cal] {side} orientation detected"
        for step in range(1, steps + 1):
            t += PROGRESS_STEP_US
            done = (i * steps + step) * 100 // (len(parts) * steps)
            yield t, f"[cal] progress <{done}>"
        if side:
            yield t, f"[cal] {side} side done, rotate to a different side"
    yield t, f"[cal] calibration done: {kind.name}"


class Calibration:
    """One calibration at a time, stepped by sim time; `say` sends each message (STATUSTEXT)."""

    def __init__(self, say: Callable[[str], None]) -> None:
        self._say = say
        self._script: Iterator[tuple[int, str]] | None = None
        self._next: tuple[int, str] | None = None
        self._start_us = 0

    @property
    def running(self) -> bool:
        return self._script is not None

    def start(self, kind: CalibrationKind, now_us: int) -> None:
        self._script = _script(kind)
        self._start_us = now_us
        self._next = next(self._script)

    def cancel(self) -> None:
        if self._script is not None:
            self._script = None
            self._next = None
            self._say("[cal] calibration cancelled")

    def tick(self, now_us: int) -> None:
        while self._script is not None and self._next is not None:
            at, text = self._next
            if now_us - self._start_us < at:
                return
            self._say(text)
            self._next = next(self._script, None)
        self._script = None
