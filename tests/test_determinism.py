"""Lockstep runs are bit-for-bit repeatable for a seed, gusts and sensor noise included."""

from __future__ import annotations

from skytrack.sim import VehicleConfig, WindConfig
from tests.conftest import lockstep_sitl


def _fly(seed: int) -> list[tuple]:
    sim = lockstep_sitl(seed=seed, vehicle=VehicleConfig(wind=WindConfig(north_mps=2.0, gust_std_mps=1.0)))
    sim.autopilot.arm()
    sim.autopilot.takeoff()
    out = []
    for _ in range(10):
        sim.step(250)
        s = sim.vehicle.state()
        out.append((s.position, s.velocity, s.attitude, s.battery_charge))
    return out


def test_same_seed_same_flight_bit_for_bit():
    assert _fly(7) == _fly(7)


def test_other_seed_other_gusts():
    assert _fly(7) != _fly(8)
