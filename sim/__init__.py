"""The simulated world and vehicle.

`sim` owns physics and time: JSBSim's F450 multirotor, wind, battery and
sensor noise, stepped by a seeded clock. It knows nothing of MAVLink; the
autopilot in `service` drives it through its ESC inputs.
"""

from skytrack.sim.clock import SimClock
from skytrack.sim.config import BatteryConfig, NoiseConfig, VehicleConfig, WindConfig
from skytrack.sim.vehicle import Multicopter, VehicleState

__all__ = [
    "BatteryConfig",
    "Multicopter",
    "NoiseConfig",
    "SimClock",
    "VehicleConfig",
    "VehicleState",
    "WindConfig",
]
