"""Failures injected on purpose, applied by the simulator as PX4's simulation applies MAV_CMD_INJECT_FAILURE.

The autopilot's command handler sets them (once SYS_FAILURE_EN allows it); the
vehicle honours them: a motor that is off gives no thrust whatever the
autopilot commands, and a battery that fails reads empty (PX4's battery
simulator: "battery empty"), which the autopilot's battery failsafe answers;
a GPS that fails has no fix, and the autopilot, without a global position,
lands (PX4's position-loss failsafe without RC).
"""

from __future__ import annotations

from dataclasses import dataclass

MOTORS = 4


@dataclass
class Faults:
    motors_off: int = 0
    """bit i set: motor i + 1 is stopped"""
    battery_empty: bool = False
    """the battery reads empty"""
    gps_off: bool = False
    """the GPS has no fix: no global position (the autopilot's position failsafe answers)"""

    def motor_off(self, index: int) -> bool:
        return bool(self.motors_off >> index & 1)

    def set_motors(self, instance: int, off: bool) -> None:
        """Motor `instance` (1..MOTORS; 0: all of them) off or back on."""
        mask = (1 << MOTORS) - 1 if instance == 0 else 1 << (instance - 1)
        self.motors_off = self.motors_off | mask if off else self.motors_off & ~mask
