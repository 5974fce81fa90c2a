"""PX4 flight modes and their MAVLink custom-mode encoding.

PX4 packs its mode into HEARTBEAT.custom_mode as main_mode << 16 |
sub_mode << 24 (px4_custom_mode.h); ground stations decode it that way.
"""

from __future__ import annotations

from enum import Enum


class MainMode:
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class PosctlSubMode:
    POSCTL = 0
    ORBIT = 1


class AutoSubMode:
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8


class FlightMode(Enum):
    """The modes this autopilot flies, each with its (main, sub) PX4 mode."""

    MANUAL = (MainMode.MANUAL, 0)
    STABILIZED = (MainMode.STABILIZED, 0)
    ACRO = (MainMode.ACRO, 0)
    ALTCTL = (MainMode.ALTCTL, 0)
    POSCTL = (MainMode.POSCTL, PosctlSubMode.POSCTL)
    ORBIT = (MainMode.POSCTL, PosctlSubMode.ORBIT)  # entered by MAV_CMD_DO_ORBIT, as PX4's
    TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
    HOLD = (MainMode.AUTO, AutoSubMode.LOITER)
    MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
    RTL = (MainMode.AUTO, AutoSubMode.RTL)
    LAND = (MainMode.AUTO, AutoSubMode.LAND)
    FOLLOW = (MainMode.AUTO, AutoSubMode.FOLLOW_TARGET)  # PX4's Follow Me (FOLLOW_TARGET messages)
    OFFBOARD = (MainMode.OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def label(self) -> str:
        return _LABELS[self]

    @classmethod
    def from_px4(cls, main: int, sub: int) -> FlightMode | None:
        """The mode for a PX4 (main, sub) pair, or None if this autopilot lacks it."""
        if main == MainMode.AUTO and sub == AutoSubMode.READY:
            sub = AutoSubMode.LOITER
        if main in (MainMode.MANUAL, MainMode.STABILIZED, MainMode.ACRO, MainMode.ALTCTL, MainMode.OFFBOARD):
            sub = 0  # PX4 ignores their sub mode
        elif main == MainMode.POSCTL and sub != PosctlSubMode.ORBIT:
            sub = 0  # Position's SLOW is plain Position here
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        return cls.from_px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


STICK_MODES = frozenset({FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ACRO, FlightMode.ALTCTL})
"""Modes flown from the sticks alone (MANUAL_CONTROL): they need a manual control input to start."""

_LABELS = {
    FlightMode.MANUAL: "Manual",
    FlightMode.STABILIZED: "Stabilized",
    FlightMode.ACRO: "Acro",
    FlightMode.ALTCTL: "Altitude",
    FlightMode.POSCTL: "Position",
    FlightMode.ORBIT: "Orbit",
    FlightMode.TAKEOFF: "Takeoff",
    FlightMode.HOLD: "Hold",
    FlightMode.MISSION: "Mission",
    FlightMode.RTL: "Return",
    FlightMode.LAND: "Land",
    FlightMode.FOLLOW: "Follow Me",
    FlightMode.OFFBOARD: "Offboard",
}
