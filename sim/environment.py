"""Wind and battery: the parts of the environment JSBSim does not model for us."""

from __future__ import annotations

import math

import numpy as np

from skytrack.sim.config import BatteryConfig, WindConfig

HP_TO_W = 745.699872


class Wind:
    """Steady wind plus first-order Gauss-Markov gusts, seeded and stepped at physics rate."""

    def __init__(self, config: WindConfig, rng: np.random.Generator, dt: float) -> None:
        self.config = config
        self._rng = rng
        self._decay = math.exp(-dt / config.gust_time_constant_s)
        self._drive = config.gust_std_mps * math.sqrt(1.0 - self._decay**2)
        self.gust = [0.0, 0.0, 0.0]

    def step(self) -> tuple[float, float, float]:
        c = self.config
        if self._drive > 0.0:
            n = self._rng.standard_normal(3)
            g = self.gust
            g[0] = g[0] * self._decay + self._drive * n[0]
            g[1] = g[1] * self._decay + self._drive * n[1]
            g[2] = g[2] * self._decay + self._drive * n[2]
        g = self.gust
        return (c.north_mps + g[0], c.east_mps + g[1], c.down_mps + g[2])


class Battery:
    """Coulomb counting with a linear open-circuit curve and resistive sag."""

    CELL_FULL_V = 4.2
    CELL_EMPTY_V = 3.5

    def __init__(self, config: BatteryConfig) -> None:
        self.config = config
        self.charge = config.initial_charge
        self.current_a = config.avionics_current_a
        self.consumed_mah = 0.0
        self.voltage_v = self._open_circuit()

    def _open_circuit(self) -> float:
        cell = self.CELL_EMPTY_V + (self.CELL_FULL_V - self.CELL_EMPTY_V) * self.charge
        return self.config.cells * cell

    def step(self, shaft_power_w: float, dt: float) -> None:
        c = self.config
        ocv = self._open_circuit()
        self.current_a = shaft_power_w / c.drive_efficiency / max(ocv, 1.0) + c.avionics_current_a
        used_mah = self.current_a * dt / 3.6
        self.consumed_mah += used_mah
        self.charge = max(0.0, self.charge - used_mah / c.capacity_mah)
        self.voltage_v = max(0.0, ocv - self.current_a * c.internal_resistance_ohm)
