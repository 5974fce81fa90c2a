"""The simulated clock.

Time is an integer count of microseconds so that lockstep runs are bit-for-bit
repeatable: no float accumulates rounding error over a long flight. The clock
only counts; pacing against the wall clock (real time with a speed factor) is
the runner's job (`service.sitl`).
"""

from __future__ import annotations


class SimClock:
    """Counts physics steps of a fixed length."""

    def __init__(self, rate_hz: float) -> None:
        step_us = 1e6 / rate_hz
        if rate_hz <= 0 or abs(step_us - round(step_us)) > 1e-9:
            raise ValueError(f"physics rate {rate_hz} Hz must give a whole number of microseconds per step")
        self.rate_hz = rate_hz
        self.step_us = int(round(step_us))
        self.steps = 0

    @property
    def time_us(self) -> int:
        return self.steps * self.step_us

    @property
    def time_s(self) -> float:
        return self.time_us * 1e-6

    @property
    def dt(self) -> float:
        return self.step_us * 1e-6

    def advance(self) -> None:
        self.steps += 1
