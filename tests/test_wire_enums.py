"""Our enums carry MAVLink's numbers: checked against pymavlink's generated dialect."""

from pymavlink.dialects.v20 import common as M

from skytrack.service.autopilot import CommandResult, LandedState, Severity
from skytrack.service.mission import MissionResult
from skytrack.service.modes import FlightMode


def test_enums_match_mavlink():
    for e in MissionResult:
        assert getattr(M, "MAV_MISSION_" + e.name) == e.value, e
    for e in CommandResult:
        if e is CommandResult.CANCELLED:  # PX4 still answers 6 (DO_LAND_START); common.xml dropped it
            assert e.value == 6 and not hasattr(M, "MAV_RESULT_CANCELLED")
            continue
        assert getattr(M, "MAV_RESULT_" + e.name) == e.value, e
    for e in Severity:
        assert getattr(M, "MAV_SEVERITY_" + e.name) == e.value, e
    for e in LandedState:
        assert getattr(M, "MAV_LANDED_STATE_" + e.name) == e.value, e


def test_px4_custom_mode_encoding():
    assert FlightMode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    for mode in FlightMode:
        assert FlightMode.from_custom_mode(mode.custom_mode) is mode
    assert FlightMode.from_custom_mode(1 << 16) is FlightMode.MANUAL
    assert FlightMode.from_custom_mode(8 << 16) is None  # Rattitude (legacy) is not emulated
