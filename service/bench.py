"""The lockstep benchmark: how much faster than real time physics + autopilot run."""

from __future__ import annotations

import time

from service.autopilot import OffboardFrame, OffboardSetpoint
from service.config import SitlConfig
from service.modes import FlightMode
from service.sitl import Sitl


def realtime_factor(seconds: float = 60.0) -> dict[str, float]:
    """Fly a takeoff, then offboard velocity legs, in lockstep; time only the stepping."""
    sim = Sitl(SitlConfig(params_file=None, camera=False), with_mavlink=False)
    ap = sim.autopilot
    ap.arm()
    ap.takeoff()
    steps = int(seconds * sim.clock.rate_hz)
    leg = int(5 * sim.clock.rate_hz)
    start = time.perf_counter()
    for i in range(steps):
        if i > leg and i % leg == 0:
            v = 2.0 if (i // leg) % 2 else -2.0
            ap.set_offboard_setpoint(OffboardSetpoint(OffboardFrame.LOCAL_NED, velocity=(v, 0.0, 0.0)))
            if ap.mode is not FlightMode.OFFBOARD:
                ap.set_mode(FlightMode.OFFBOARD)
        elif ap.mode is FlightMode.OFFBOARD and i % 25 == 0:
            ap.set_offboard_setpoint(ap.offboard)
        sim.step()
    elapsed = time.perf_counter() - start
    return {"realtime_factor": seconds / elapsed, "us_per_step": elapsed / steps * 1e6}
