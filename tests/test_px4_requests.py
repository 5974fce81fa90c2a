"""What ground stations ask an autopilot when they connect, and the commands QGroundControl, MAVProxy and
MAVSDK's examples send, against a real `skytrack sitl` over loopback with pymavlink.

Identity (AUTOPILOT_VERSION's git hash, PROTOCOL_VERSION, AVAILABLE_MODES, CURRENT_MODE,
GIMBAL_DEVICE_INFORMATION, MESSAGE_INTERVAL), then one flight: DO_SET_HOME, DO_PAUSE_CONTINUE,
DO_LAND_START, and Return to the moved home."""

from __future__ import annotations

import math
import struct
import subprocess
import time
import zlib

import pytest
from pymavlink import mavutil

from skytrack.service.ftp_protocol import param_pck
from skytrack.service.identity import ProtocolVersionMessage
from skytrack.service.modes import FlightMode
from skytrack.service.params import PARAMS, ParamStore
from tests.conftest import REPO
from tests.test_mavlink_pymavlink import _gcs, _item, _param_set, _upload

M = mavutil.mavlink
ACCEPTED, DENIED, CANCELLED = 0, 2, 6
AUTO, MISSION, LOITER = 4, 4, 3
NAN = float("nan")


def _payload(gcs, msgid: int, timeout: float = 3.0) -> bytes:
    """The payload of a message the client's `common` dialect does not know (PROTOCOL_VERSION), seen
    already or within `timeout` (MAVLink 2 trims its trailing zeros)."""
    msg = gcs.last.get(f"UNKNOWN_{msgid}") or gcs.recv(f"UNKNOWN_{msgid}", timeout)
    assert msg is not None, f"no message {msgid}"
    frame = bytes(msg.data)  # the whole MAVLink 2 frame: a 10-byte header, its length at [1]
    return frame[10 : 10 + frame[1]]


def _head_hash() -> str:
    out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True)
    return out.stdout.strip() if out.returncode == 0 else ""


def test_identity_a_ground_station_asks_for_at_connect(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for)

    # AUTOPILOT_VERSION: the git hash as MAVSDK's info plugin reads it (the bytes back to front, as hex)
    head = _head_hash()
    if not head:
        pytest.skip("not a git checkout: the SITL reports no hash")
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
    version = gcs.last["AUTOPILOT_VERSION"]
    assert bytes(reversed(version.flight_custom_version)).hex() == head[:16]

    # PROTOCOL_VERSION, by its own command and by REQUEST_MESSAGE (it comes before the ACK)
    for command, params in ((M.MAV_CMD_REQUEST_PROTOCOL_VERSION, (1,)), (M.MAV_CMD_REQUEST_MESSAGE, (300,))):
        gcs.last.pop("UNKNOWN_300", None)
        assert gcs.command(command, *params) == ACCEPTED
        data = _payload(gcs, 300)
        size = ProtocolVersionMessage.unpacker.size
        assert ProtocolVersionMessage.unpacker.unpack(data.ljust(size, b"\0"))[:3] == (200, 100, 200)

    # AVAILABLE_MODES: every mode flown here, named; one by index; an index out of range DENIED
    gcs.drain()
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 435, 0) == ACCEPTED
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 435, 99) == DENIED

    # MESSAGE_INTERVAL answers GET_MESSAGE_INTERVAL
    assert gcs.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE) == ACCEPTED
    interval = gcs.last["MESSAGE_INTERVAL"]  # sent before the ACK, as every reply here
    assert interval.message_id == M.MAVLINK_MSG_ID_ATTITUDE and interval.interval_us > 0

    # GIMBAL_DEVICE_INFORMATION: the simulated gimbal, with a vendor and a model
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION) == ACCEPTED
    gimbal = gcs.last["GIMBAL_DEVICE_INFORMATION"]
    assert gimbal.vendor_name == "skytrack" and gimbal.model_name
    assert gimbal.pitch_min < 0 < gimbal.pitch_max and gimbal.gimbal_device_id == 1


def test_available_and_current_modes(sitl_process, client_for):
    from pymavlink.dialects.v20 import development

    _, gcs = _gcs(sitl_process, client_for)
    gcs.conn.mav = development.MAVLink(gcs.conn, srcSystem=255, srcComponent=190)  # decodes them
    gcs.mav = gcs.conn.mav
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 435, 0, 0, 0, 0, 0, 0)
    names = {}
    while len(names) < len(FlightMode):
        m = gcs.recv("AVAILABLE_MODES", 3)
        assert m is not None, names
        assert m.number_modes == len(FlightMode)
        names[m.mode_index] = (m.mode_name, m.custom_mode)
    assert {n for n, _ in names.values()} == {mode.label for mode in FlightMode}
    assert (FlightMode.MISSION.label, FlightMode.MISSION.custom_mode) in names.values()
    # CURRENT_MODE: streamed, and on a change at once
    now = gcs.recv("CURRENT_MODE", 5)
    assert now is not None and now.custom_mode == FlightMode.HOLD.custom_mode
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)  # Position
    changed = gcs.recv("CURRENT_MODE", 3, cond=lambda m: m.custom_mode == FlightMode.POSCTL.custom_mode)
    assert changed is not None and changed.standard_mode == development.MAV_STANDARD_MODE_POSITION_HOLD


def _ned(home, item) -> tuple[float, float]:
    return ((item[8] - home.latitude) * 1e-7 * 111_200, (item[9] - home.longitude) * 1e-7 * 75_300)


def test_set_home_pause_continue_land_start_and_return(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for)
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 5)
    assert _param_set(gcs, "RTL_RETURN_ALT", 8.0, M.MAV_PARAM_TYPE_REAL32) is not None

    # no mission landing planned yet: DO_LAND_START is CANCELLED, as PX4's navigator answers it
    assert gcs.command(M.MAV_CMD_DO_LAND_START) == CANCELLED

    # DO_SET_HOME: a non-finite position is DENIED; a given one moves HOME_POSITION
    assert gcs.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, NAN, NAN, NAN) == DENIED
    new_lat, new_lon = home.latitude * 1e-7, (home.longitude + int(12.0 / 75_300 * 1e7)) * 1e-7
    assert gcs.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, new_lat, new_lon, home.altitude / 1000) == ACCEPTED
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    moved = gcs.recv("HOME_POSITION", 5)
    assert abs(moved.y - 12.0) < 0.2 and abs(moved.x) < 0.2, (moved.x, moved.y)

    items = [
        _item(home, M.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        _item(home, M.MAV_CMD_NAV_WAYPOINT, dn=10.0, alt=5.0),
        _item(home, M.MAV_CMD_NAV_LOITER_TIME, dn=20.0, alt=5.0, p1=120.0),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_LAND_START, 0, 1, 0, 0, 0, 0, 0, 0, 0.0),
        _item(home, M.MAV_CMD_NAV_WAYPOINT, dn=-8.0, alt=5.0),
        _item(home, M.MAV_CMD_NAV_LAND, dn=-8.0, alt=0.0),
    ]
    assert _upload(gcs, items) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == ACCEPTED
    gcs.wait_for(lambda m: m.seq == 2, 60, "the loiter item", "MISSION_CURRENT")

    # DO_PAUSE_CONTINUE: pause holds, continue resumes the same item
    assert gcs.command(M.MAV_CMD_DO_PAUSE_CONTINUE, 0) == ACCEPTED
    gcs.wait_for(lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 24) & 0xFF == LOITER, 5, "Hold",
                 "HEARTBEAT")  # fmt: skip
    assert gcs.command(M.MAV_CMD_DO_PAUSE_CONTINUE, 1) == ACCEPTED
    resumed = gcs.wait_for(lambda m: m.mission_mode == 1, 5, "the mission again", "MISSION_CURRENT")
    assert resumed.seq == 2

    # DO_LAND_START: the mission jumps to its landing marker, flies the approach and lands there
    assert gcs.command(M.MAV_CMD_DO_LAND_START) == ACCEPTED
    gcs.wait_for(lambda m: m.seq >= 3, 5, "the landing sequence", "MISSION_CURRENT")
    gcs.wait_for(lambda m: m.seq == 5, 60, "the land item", "MISSION_ITEM_REACHED")
    landed = gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        60,
        "disarm after the landing",
        "HEARTBEAT",
    )
    assert landed is not None
    pos = gcs.recv("LOCAL_POSITION_NED", 3)
    assert math.hypot(pos.x - _ned(home, items[5])[0], pos.y) < 1.5, (pos.x, pos.y)

    # Return flies to the moved home, not to where the vehicle booted
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    gcs.wait_for(lambda m: m.z < -2.0, 30, "takeoff")
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        90,
        "disarm after Return",
        "HEARTBEAT",
    )
    pos = gcs.recv("LOCAL_POSITION_NED", 3)
    assert math.hypot(pos.x - moved.x, pos.y - moved.y) < 1.5, (pos.x, pos.y)


def test_log_protocol_lists_and_serves_the_flight_log(sitl_process, client_for):
    sitl, gcs = _gcs(sitl_process, client_for)
    gcs.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    entry = gcs.recv("LOG_ENTRY", 5)
    assert entry is not None and entry.num_logs == len(sitl.tlogs()) >= 1
    newest = sitl.tlogs()[-1] if len(sitl.tlogs()) == 1 else None
    assert entry.id == 0 and entry.size > 0

    # the log as it was listed, in 90-byte LOG_DATA chunks, equals the file's start (it goes on growing)
    n = min(entry.size, 4000)
    gcs.mav.log_request_data_send(1, 1, 0, 0, n)
    got = bytearray()
    while len(got) < n:
        chunk = gcs.recv("LOG_DATA", 5, cond=lambda m, at=len(got): m.id == 0 and m.ofs == at)
        assert chunk is not None, f"LOG_DATA stopped at {len(got)}"
        got += bytes(chunk.data[: chunk.count])
    assert newest is not None and bytes(got) == newest.read_bytes()[:n]
    gcs.mav.log_request_end_send(1, 1)

    # a log that does not exist: one empty LOG_DATA, not silence
    gcs.mav.log_request_data_send(1, 1, 7, 0, 1000)
    empty = gcs.recv("LOG_DATA", 5, cond=lambda m: m.id == 7)
    assert empty is not None and empty.count == 0


def _stream(gcs, send, seconds, until=None):
    """Call `send()` at 20 Hz for up to `seconds` (wall), or until `until(msg)` holds for a LOCAL_POSITION_NED
    or ATTITUDE; returns the last of each seen."""
    end = time.monotonic() + seconds
    seen = {}
    while time.monotonic() < end:
        send()
        deadline = time.monotonic() + 0.05
        while (left := deadline - time.monotonic()) > 0:
            m = gcs.recv(["LOCAL_POSITION_NED", "ATTITUDE"], left)
            if m is not None:
                seen[m.get_type()] = m
                if until is not None and until(m):
                    return seen
    assert until is None, f"timed out; last seen {seen}"
    return seen


def _fly_attitude(gcs, seconds, q=(1.0, 0, 0, 0), thrust=0.2, mask=0b0000_0111, rates=(0, 0, 0), until=None):
    """Stream SET_ATTITUDE_TARGET (see _stream)."""
    return _stream(
        gcs, lambda: gcs.mav.set_attitude_target_send(0, 1, 1, mask, list(q), *rates, thrust), seconds, until
    )


def test_offboard_attitude_and_body_rates(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=2.0)
    hover = 0.172  # MPC_THR_HOVER of the F450
    # a test process that stalls on a loaded machine must not look like an offboard link gone quiet
    assert _param_set(gcs, "COM_OF_LOSS_T", 5.0, M.MAV_PARAM_TYPE_REAL32) is not None
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    _fly_attitude(gcs, 0.3, thrust=0.0)  # setpoints stream before Offboard may start, as PX4 requires
    assert gcs.set_mode(6) == ACCEPTED

    # level, thrust above hover: it lifts off and climbs
    def position(test):
        return lambda m: m.get_type() == "LOCAL_POSITION_NED" and test(m)

    _fly_attitude(gcs, 20, thrust=hover * 1.3, until=position(lambda m: m.z < -6))
    # rolled 15 degrees right, thrust to hold height: it accelerates east
    roll = math.radians(15)
    q = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    seen = _fly_attitude(gcs, 15, q=q, thrust=hover / math.cos(roll), until=position(lambda m: m.vy > 2.0))
    assert abs(seen["ATTITUDE"].roll - roll) < math.radians(4), seen["ATTITUDE"].roll
    # body rates alone (attitude ignored): a yaw rate turns it
    start_yaw = _fly_attitude(gcs, 1.0, thrust=hover)["ATTITUDE"].yaw

    def turned(m):
        return m.get_type() == "ATTITUDE" and abs(wrap(m.yaw - start_yaw)) > 1.0

    _fly_attitude(gcs, 15, thrust=hover, mask=0b1000_0011, rates=(0, 0, 0.6), until=turned)
    # a setpoint PX4 would drop (NaN attitude) is dropped with a warning; the vehicle flies on
    gcs.mav.set_attitude_target_send(0, 1, 1, 0b111, [NAN, 0, 0, 0], 0, 0, 0, hover)
    _fly_attitude(gcs, 1.0, thrust=hover)
    assert any("Offboard setpoint dropped" in t for t in gcs.statustexts), gcs.statustexts[-5:]
    # thrust below hover: it descends, the land detector lands it and it disarms
    _fly_attitude(gcs, 60, thrust=hover * 0.8, until=position(lambda m: m.z > -0.3 and abs(m.vz) < 0.2))
    gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        30,
        "disarm after landing on attitude setpoints",
        "HEARTBEAT",
    )


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_do_orbit_circles_the_centre_facing_it(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=4.0)
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 5)
    assert gcs.command(M.MAV_CMD_DO_ORBIT, 10, 2, 0, 0, NAN, NAN, NAN) == 1  # on the ground: not yet
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    gcs.wait_for(lambda m: m.z < -2.2, 30, "takeoff")
    assert gcs.command(M.MAV_CMD_DO_ORBIT, 0.2, 2, 0, 0, NAN, NAN, NAN) == DENIED  # radius below 1 m
    # a circle of 8 m, clockwise at 3 m/s, around a point 10 m north of home, 6 m up
    lat = (home.latitude + int(10.0 / 111_200 * 1e7)) * 1e-7
    alt = home.altitude / 1000 + 6.0
    assert gcs.command(M.MAV_CMD_DO_ORBIT, 8, 3, 0, 0, lat, home.longitude * 1e-7, alt) == ACCEPTED
    gcs.wait_for(lambda m: m.get_srcComponent() == 1 and m.custom_mode == FlightMode.ORBIT.custom_mode, 5,
                 "Orbit mode", "HEARTBEAT")  # fmt: skip
    status = gcs.recv("ORBIT_EXECUTION_STATUS", 5)
    assert status is not None and abs(status.radius - 8) < 0.01
    # once on the circle: the radius holds, the speed is tangential, the nose points at the centre
    gcs.wait_for(lambda m: abs(math.hypot(m.x - 10, m.y) - 8) < 0.5 and abs(m.z + 6) < 0.5, 40, "the circle")
    angles, errors = [], []
    end = time.monotonic() + 60
    while time.monotonic() < end and (not angles or abs(angles[-1] - angles[0]) < 2 * math.pi):
        pos = gcs.recv("LOCAL_POSITION_NED", 2)
        att = gcs.last.get("ATTITUDE")
        a = math.atan2(pos.y, pos.x - 10)
        angles.append(a if not angles else angles[-1] + wrap(a - angles[-1]))
        errors.append(abs(math.hypot(pos.x - 10, pos.y) - 8))
        if att is not None and len(angles) > 30:
            to_centre = math.atan2(-pos.y, 10 - pos.x)
            assert abs(wrap(att.yaw - to_centre)) < math.radians(25), (att.yaw, to_centre)
        assert abs(pos.z + 6) < 1.0, pos.z
    assert angles[-1] - angles[0] > 2 * math.pi, "a full clockwise circle (north towards east)"
    assert max(errors) < 1.5, max(errors)
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED


def _euler(q) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def test_region_of_interest_turns_the_nose_and_the_camera(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=4.0)
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 5)
    assert gcs.command(M.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0, 0, 0, NAN, NAN, NAN) == DENIED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    gcs.wait_for(lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 24) & 0xFF == LOITER, 30,
                 "Hold after takeoff", "HEARTBEAT")  # fmt: skip
    up = -gcs.recv("LOCAL_POSITION_NED", 3).z
    # a point on the ground 20 m east of home
    lon = (home.longitude + int(20.0 / 75_300 * 1e7)) * 1e-7
    assert gcs.command(M.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0, 0, 0, home.latitude * 1e-7, lon,
                       home.altitude / 1000) == ACCEPTED  # fmt: skip
    gcs.wait_for(lambda m: abs(wrap(m.yaw - math.pi / 2)) < math.radians(5), 30, "the nose east", "ATTITUDE")

    def camera_on_roi(m):
        _, pitch, yaw = _euler(m.q)
        return abs(wrap(yaw)) < math.radians(5) and abs(pitch + math.atan2(up, 20)) < math.radians(4)

    gcs.wait_for(camera_on_roi, 20, "the camera on the point", "GIMBAL_DEVICE_ATTITUDE_STATUS")
    assert gcs.command(M.MAV_CMD_DO_SET_ROI_NONE) == ACCEPTED
    assert gcs.command(M.MAV_CMD_DO_SET_ROI, M.MAV_ROI_NONE) == ACCEPTED


def _cal_texts(gcs, mark: int, until: str, timeout: float = 30.0) -> list[str]:
    """The "[cal]" STATUSTEXTs since `mark` (an index into gcs.statustexts, which every read records) up
    to and including one that starts with `until`."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        texts = [t for t in gcs.statustexts[mark:] if t.startswith("[cal]")]
        for i, text in enumerate(texts):
            if text.startswith(until):
                return texts[: i + 1]
        gcs.recv("STATUSTEXT", 0.5)
    raise AssertionError(f"no {until!r}; got {gcs.statustexts[mark:]}")


def test_calibration_speaks_px4s_protocol_and_reboot_restarts_the_autopilot(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=4.0)
    cal = M.MAV_CMD_PREFLIGHT_CALIBRATION
    assert gcs.command(cal, 0, 0, 0, 1) == 3  # RC calibration: not simulated, UNSUPPORTED
    # gyro: started, progress to 100, done
    mark = len(gcs.statustexts)
    assert gcs.command(cal, 1) == ACCEPTED
    texts = _cal_texts(gcs, mark, "[cal] calibration done: gyro")
    assert texts[0] == "[cal] calibration started: 2 gyro" and "[cal] progress <100>" in texts
    progress = [int(t[len("[cal] progress <") : -1]) for t in texts if t.startswith("[cal] progress")]
    assert progress == sorted(progress) and progress[-1] == 100
    # the accelerometer: every side, in turn; arming is refused meanwhile
    mark = len(gcs.statustexts)
    assert gcs.command(cal, 0, 0, 0, 0, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != ACCEPTED
    assert gcs.command(cal, 0, 0, 0, 0, 2) == 1  # one at a time
    texts = _cal_texts(gcs, mark, "[cal] calibration done: accel")
    for side in ("down", "up", "left", "right", "front", "back"):
        assert (
            f"[cal] {side} orientation detected" in texts
            and f"[cal] {side} side done, rotate to a different side" in texts
        )
    # cancelled half-way: all parameters 0
    mark = len(gcs.statustexts)
    assert gcs.command(cal, 0, 1) == ACCEPTED
    _cal_texts(gcs, mark, "[cal] pending")
    assert gcs.command(cal, 0, 0, 0, 0, 0, 0, 0) == ACCEPTED
    _cal_texts(gcs, mark, "[cal] calibration cancelled")

    # reboot: refused armed; disarmed, the autopilot starts over behind the same link
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == DENIED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED
    before = gcs.recv("ATTITUDE", 3).time_boot_ms
    assert before > 5000
    assert gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == ACCEPTED
    assert gcs.recv("STATUSTEXT", 5, cond=lambda m: m.text == "Rebooted") is not None
    assert gcs.recv("ATTITUDE", 3).time_boot_ms < before
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED


def test_gps_failure_injected_lands_and_blocks_arming_until_it_returns(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=4.0)
    inject, gps = M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS
    assert _param_set(gcs, "SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32) is not None
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    gcs.wait_for(lambda m: m.z < -2.2, 30, "takeoff")
    assert gcs.command(inject, gps, M.FAILURE_TYPE_OFF, 0) == ACCEPTED
    gcs.wait_for(lambda m: m.fix_type <= M.GPS_FIX_TYPE_NO_FIX, 5, "no fix", "GPS_RAW_INT")
    gcs.wait_for(lambda m: not m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS, 5,
                 "GPS unhealthy", "SYS_STATUS")  # fmt: skip
    gcs.wait_for(lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 24) & 0xFF == 6, 10,
                 "the position failsafe's Land", "HEARTBEAT")  # fmt: skip
    assert any("no global position" in t for t in gcs.statustexts), gcs.statustexts[-5:]
    gcs.wait_for(lambda m: m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 60,
                 "disarm after the landing", "HEARTBEAT")  # fmt: skip
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != ACCEPTED  # no fix, no arming
    assert gcs.command(inject, gps, M.FAILURE_TYPE_OK, 0) == ACCEPTED
    gcs.wait_for(lambda m: m.fix_type == M.GPS_FIX_TYPE_3D_FIX, 5, "the fix back", "GPS_RAW_INT")
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED


def _sticks(gcs, seconds, x=0, y=0, z=500, r=0, until=None):
    """Stream MANUAL_CONTROL (a joystick, as QGroundControl's; see _stream)."""
    return _stream(gcs, lambda: gcs.mav.manual_control_send(1, x, y, z, r, 0), seconds, until)


def test_altitude_stabilized_and_acro_from_the_sticks(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=4.0)
    ALTCTL, ACRO, STABILIZED = 2, 5, 7
    # a test process that stalls on a loaded machine must not look like a joystick gone quiet
    assert _param_set(gcs, "COM_RC_LOSS_T", 3.0, M.MAV_PARAM_TYPE_REAL32) is not None
    assert gcs.set_mode(ALTCTL) == 1  # no manual control input yet: refused, as PX4 without RC
    said = gcs.recv("STATUSTEXT", 3, cond=lambda m: "no manual control" in m.text)  # after the ACK
    assert said is not None, gcs.statustexts[-3:]
    _sticks(gcs, 0.5)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.set_mode(ALTCTL) == ACCEPTED

    def position(test):
        return lambda m: m.get_type() == "LOCAL_POSITION_NED" and test(m)

    # Altitude: throttle up climbs; centred, it holds its height; stick forward, it flies north
    _sticks(gcs, 20, z=850, until=position(lambda m: m.z < -6))
    _sticks(gcs, 2)
    z0 = _sticks(gcs, 0.5)["LOCAL_POSITION_NED"].z
    z1 = _sticks(gcs, 3)["LOCAL_POSITION_NED"].z
    assert abs(z1 - z0) < 0.5, (z0, z1)
    seen = _sticks(gcs, 10, x=500, until=position(lambda m: m.vx > 2.0))
    assert abs(seen["LOCAL_POSITION_NED"].z - z1) < 1.5
    _sticks(gcs, 3)
    # Stabilized: the sticks tilt it, the throttle is the thrust (mid-stick hovers)
    assert gcs.set_mode(STABILIZED) == ACCEPTED
    seen = _sticks(gcs, 1.5, y=300, z=520)
    assert abs(seen["ATTITUDE"].roll - math.radians(0.3 * 35)) < math.radians(3), seen["ATTITUDE"].roll
    # Acro: the sticks are body rates; a yaw stick turns it
    assert gcs.set_mode(ACRO) == ACCEPTED
    start = _sticks(gcs, 0.3, z=520)["ATTITUDE"].yaw
    seen = _sticks(
        gcs, 10, z=520, r=500, until=lambda m: m.get_type() == "ATTITUDE" and abs(wrap(m.yaw - start)) > 1
    )
    assert seen["ATTITUDE"].yawspeed > math.radians(30)
    assert gcs.set_mode(ALTCTL) == ACCEPTED
    _sticks(gcs, 2)
    # the joystick goes quiet: PX4's manual-control-loss failsafe returns home
    gcs.wait_for(lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 24) & 0xFF == 5, 10,
                 "Return after the sticks go quiet", "HEARTBEAT")  # fmt: skip
    assert any("manual control lost" in t for t in gcs.statustexts), gcs.statustexts[-5:]


def test_uploaded_geofence_is_enforced_and_reported(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=4.0)
    fence = M.MAV_SYS_STATUS_GEOFENCE
    status = gcs.recv("SYS_STATUS", 5)
    assert (
        status.onboard_control_sensors_present & fence and not status.onboard_control_sensors_enabled & fence
    )
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 5)

    def vertex(command, dn, de, p1):
        lat = home.latitude + int(dn / 111_200 * 1e7)
        lon = home.longitude + int(de / 75_300 * 1e7)
        return (M.MAV_FRAME_GLOBAL_INT, command, 0, 1, p1, 0, 0, 0, lat, lon, 0.0)

    # refused: a polygon of two vertices, a mission command in the fence list
    assert _upload(gcs, [vertex(5001, 0, 0, 2), vertex(5001, 1, 1, 2)], 1) == M.MAV_MISSION_INVALID_PARAM1
    assert _upload(gcs, [vertex(M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0)], 1) == M.MAV_MISSION_UNSUPPORTED
    # a 40 m square around home to stay in, and a circle of 3 m, 10 m east, to stay out of
    square = [vertex(5001, n, e, 4) for n, e in ((-20, -20), (20, -20), (20, 20), (-20, 20))]
    assert _upload(gcs, [*square, vertex(5004, 0, 10, 3)], 1) == M.MAV_MISSION_ACCEPTED
    gcs.wait_for(lambda m: m.onboard_control_sensors_enabled & fence, 5, "the fence enabled", "SYS_STATUS")

    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    gcs.wait_for(lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 24) & 0xFF == LOITER, 30,
                 "Hold after takeoff", "HEARTBEAT")  # fmt: skip
    # fly north, out of the square: GF_ACTION 2 holds it at the fence
    lat = (home.latitude + int(80.0 / 111_200 * 1e7)) * 1e-7
    assert gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, home.longitude * 1e-7, NAN) == ACCEPTED
    said = gcs.recv("STATUSTEXT", 30, cond=lambda m: "outside the inclusion fence" in m.text)
    assert said is not None, gcs.statustexts[-5:]
    gcs.wait_for(lambda m: not m.onboard_control_sensors_health & fence, 5, "the breach", "SYS_STATUS")
    stop = gcs.wait_for(lambda m: math.hypot(m.vx, m.vy) < 0.3, 20, "the vehicle held")
    assert 19 < stop.x < 45, stop.x  # held after braking (it was bound for 80 m)


class _Ftp:
    """A bare MAVLink FTP client over pymavlink: one request, its replies."""

    HEADER = struct.Struct("<HBBBBBBI")

    def __init__(self, gcs):
        self.gcs, self.seq = gcs, 0

    def request(self, opcode, data=b"", session=0, offset=0, size=None, replies=1, timeout=5.0):
        self.seq += 1
        size = len(data) if size is None else size
        payload = (self.HEADER.pack(self.seq, session, opcode, size, 0, 0, 0, offset) + data).ljust(
            251, b"\0"
        )
        self.gcs.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
        out = []
        end = time.monotonic() + timeout
        while len(out) < replies and time.monotonic() < end:
            m = self.gcs.recv("FILE_TRANSFER_PROTOCOL", 0.5)
            if m is None:
                continue
            raw = bytes(m.payload)
            seq, sess, op, n, req, burst_complete, _, ofs = self.HEADER.unpack(raw[:12])
            if req == opcode and seq == self.seq + 1:
                out.append((op, sess, ofs, raw[12 : 12 + n], burst_complete))
                if burst_complete or op == 129:
                    break
        assert out, f"no reply to FTP opcode {opcode}"
        return out


def test_ftp_serves_logs_and_parameters_and_refuses_the_rest(sitl_process, client_for):
    sitl, gcs = _gcs(sitl_process, client_for)
    ftp = _Ftp(gcs)
    ACK, NAK = 128, 129
    ((op, _, _, data, _),) = ftp.request(3, b"/")
    assert op == ACK and set(data.split(b"\0")) >= {b"Dlog", b"D@PARAM"}
    ((op, _, _, data, _),) = ftp.request(3, b"/log")
    name, size = data.split(b"\0")[0][1:].split(b"\t")
    assert name.decode() == sitl.tlogs()[-1].name and int(size) > 0
    assert ftp.request(3, b"/log", offset=5)[0][3] == bytes([6])  # past the last entry: NAK EOF
    # the flight log, opened, burst-read in 239-byte chunks: its start, byte for byte
    path = b"/log/" + name
    ((op, session, _, data, _),) = ftp.request(4, path, session=3)
    assert op == ACK and session == 3
    length = struct.unpack("<I", data)[0]
    got = bytearray()
    while len(got) < length:
        chunks = ftp.request(15, session=session, offset=len(got), size=239, replies=64)
        for op, _, ofs, data, _ in chunks:
            assert op == ACK and ofs == len(got), (op, ofs, len(got))
            got += data
    assert bytes(got) == sitl.tlogs()[-1].read_bytes()[:length]
    assert ftp.request(5, session=session, offset=length, size=239)[0][:1] == (NAK,)  # EOF
    # CRC32 of a file that does not change while it is asked: the packed parameters (all at defaults)
    ((op, _, _, data, _),) = ftp.request(14, b"@PARAM/param.pck")
    assert op == ACK and struct.unpack("<I", data)[0] == zlib.crc32(param_pck(ParamStore(None), False))
    assert ftp.request(1, session=session)[0][0] == ACK
    assert ftp.request(5, session=session, size=10)[0][3] == bytes([4])  # closed: NAK InvalidSession
    # the parameters as @PARAM/param.pck: the header counts every parameter
    ((op, session, _, data, _),) = ftp.request(4, b"@PARAM/param.pck", session=1)
    assert op == ACK
    first = ftp.request(5, session=session, size=239)[0][3]
    magic, count, total = struct.unpack("<HHH", first[:6])
    assert magic == 0x671B and count == total == len(PARAMS)
    # refusals, each with its error code
    assert ftp.request(4, b"/nothing/here")[0][3] == bytes([10])  # FileNotFound
    assert ftp.request(4, b"/log/../../etc/passwd")[0][3] == bytes([10])
    assert ftp.request(6, b"/log/new.txt")[0][3] == bytes([9])  # create: FileProtected (read-only)
    assert ftp.request(8, path)[0][3] == bytes([9])  # remove: FileProtected
    assert ftp.request(99)[0][3] == bytes([7])  # UnknownCommand
    assert ftp.request(3, b"/log", size=250)[0][3] == bytes([3])  # InvalidDataSize


def test_follow_me_flies_behind_the_target_and_holds_when_it_is_lost(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=4.0)
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 5)
    for name in ("FLW_TGT_HT", "FLW_TGT_DST", "FLW_TGT_FA", "FLW_TGT_RS", "FLW_TGT_MAX_VEL"):
        gcs.mav.param_request_read_send(1, 1, name.encode(), -1)  # MAVSDK's follow_me reads these first
        assert gcs.recv("PARAM_VALUE", 3, cond=lambda m, n=name: m.param_id == n) is not None, name
    assert _param_set(gcs, "FLW_TGT_HT", 10.0, M.MAV_PARAM_TYPE_REAL32) is not None
    assert _param_set(gcs, "FLW_TGT_DST", 6.0, M.MAV_PARAM_TYPE_REAL32) is not None
    FOLLOW = 8
    assert gcs.set_mode(AUTO, FOLLOW) == 1  # on the ground: take off first
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    gcs.wait_for(lambda m: m.z < -2.2, 30, "takeoff")
    assert gcs.set_mode(AUTO, FOLLOW) == ACCEPTED
    # the target walks north at 1.5 m/s from 10 m north of home, timed by the vehicle's clock (any load);
    # FOLLOW_TARGET about 10 times a (wall) second, as MAVSDK sends it
    pos = gcs.recv("LOCAL_POSITION_NED", 3)
    t0 = pos.time_boot_ms
    north = 10.0
    end = time.monotonic() + 120
    while pos.time_boot_ms - t0 < 20_000 and time.monotonic() < end:
        north = 10.0 + 1.5 * (pos.time_boot_ms - t0) / 1000
        lat = home.latitude + int(north / 111_200 * 1e7)
        gcs.mav.follow_target_send(0, 3, lat, home.longitude, home.altitude / 1000, [1.5, 0, 0], [0] * 3,
                                   [1, 0, 0, 0], [0] * 3, [0] * 3, 0)  # fmt: skip
        pos = gcs.recv("LOCAL_POSITION_NED", 0.1) or pos
    att = gcs.recv("ATTITUDE", 2)
    assert abs((north - 6.0) - pos.x) < 2.5 and abs(pos.y) < 1.5, (north, pos.x, pos.y)  # 6 m behind
    assert abs(pos.z + 10.0) < 1.0, pos.z  # 10 m above home
    assert abs(wrap(att.yaw)) < math.radians(20), att.yaw  # facing the target, north
    # the messages stop: after 3 s the target is lost and the vehicle holds where it is
    said = gcs.recv("STATUSTEXT", 10, cond=lambda m: "target lost" in m.text)
    assert said is not None, gcs.statustexts[-5:]
    gcs.wait_for(lambda m: math.hypot(m.vx, m.vy) < 0.3, 15, "the hold")


def _servo(gcs, until, what: str, timeout: float = 5.0):
    return gcs.wait_for(until, timeout, what, "SERVO_OUTPUT_RAW")


def test_motor_test_spins_one_motor_disarmed_as_px4_and_flight_information(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for)
    test, actuator = M.MAV_CMD_DO_MOTOR_TEST, M.MAV_CMD_ACTUATOR_TEST
    # motor 2 at 30 % for 1 s: its output alone, then back to stopped when the time is up
    assert gcs.command(test, 2, M.MOTOR_TEST_THROTTLE_PERCENT, 30, 1.0, 0) == ACCEPTED
    spun = _servo(gcs, lambda m: m.servo2_raw > 1000, "motor 2 spinning")
    assert spun.servo2_raw == 1300 and (spun.servo1_raw, spun.servo3_raw, spun.servo4_raw) == (1000,) * 3
    _servo(gcs, lambda m: m.servo2_raw == 1000, "motor 2 stopped after its 1 s")
    # QGroundControl's sliders: ACTUATOR_TEST, motor 3 as PX4's function 1103, released by a 0 timeout
    assert gcs.command(actuator, 0.5, 2.0, 0, 0, 1103) == ACCEPTED
    assert _servo(gcs, lambda m: m.servo3_raw > 1000, "motor 3 spinning").servo3_raw == 1500
    assert gcs.command(actuator, NAN, 0, 0, 0, 1103) == ACCEPTED
    _servo(gcs, lambda m: m.servo3_raw == 1000, "motor 3 released")
    # PX4's refusals: another throttle type or several motors UNSUPPORTED, no such motor or NaN DENIED
    UNSUPPORTED = 3
    assert gcs.command(test, 1, M.MOTOR_TEST_THROTTLE_PWM, 1500, 1, 0) == UNSUPPORTED
    assert gcs.command(test, 1, 0, 30, 1, 4) == UNSUPPORTED
    assert gcs.command(test, 9, 0, 30, 1, 0) == DENIED
    assert gcs.command(test, NAN, 0, 30, 1, 0) == DENIED
    assert gcs.command(actuator, 0.5, 1.0, 0, 0, 40) == UNSUPPORTED  # a servo: the F450 has none
    assert _param_set(gcs, "COM_MOT_TEST_EN", 0, M.MAV_PARAM_TYPE_INT32) is not None
    assert gcs.command(test, 1, 0, 30, 1, 0) == DENIED
    assert _param_set(gcs, "COM_MOT_TEST_EN", 1, M.MAV_PARAM_TYPE_INT32) is not None

    # FLIGHT_INFORMATION: nothing armed yet; then the arming time and flight number 1, the take-off time
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_FLIGHT_INFORMATION) == ACCEPTED
    info = gcs.last["FLIGHT_INFORMATION"]
    assert (info.arming_time_utc, info.takeoff_time_utc, info.flight_uuid) == (0, 0, 0)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(test, 1, 0, 30, 1, 0) == DENIED  # armed: no motor test
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_FLIGHT_INFORMATION) == ACCEPTED
    armed = gcs.last["FLIGHT_INFORMATION"]
    assert 0 < armed.arming_time_utc <= armed.time_boot_ms * 1000 and armed.takeoff_time_utc == 0
    assert armed.flight_uuid == 1
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    gcs.wait_for(lambda m: m.z < -1.0, 30, "takeoff")
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_FLIGHT_INFORMATION) == ACCEPTED
    flying = gcs.last["FLIGHT_INFORMATION"]
    assert flying.arming_time_utc == armed.arming_time_utc
    assert armed.arming_time_utc < flying.takeoff_time_utc <= flying.time_boot_ms * 1000


def test_component_metadata_points_at_parameter_metadata_on_ftp(sitl_process, client_for):
    import json
    import lzma

    from skytrack.service.component_metadata import ComponentMetadataMessage

    _, gcs = _gcs(sitl_process, client_for)
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 397) == ACCEPTED
    size = ComponentMetadataMessage.unpacker.size
    _, crc, uri = ComponentMetadataMessage.unpacker.unpack(_payload(gcs, 397).ljust(size, b"\0"))
    uri = uri.rstrip(b"\0").decode()
    assert uri == "mftp://etc/extras/component_general.json.xz"  # PX4's

    ftp = _Ftp(gcs)

    def download(path: str) -> bytes:
        ((op, session, _, data, _),) = ftp.request(4, path.encode(), session=2)
        assert op == 128, f"open {path}: NAK {data}"
        length, got = struct.unpack("<I", data)[0], bytearray()
        while len(got) < length:
            chunks = ftp.request(15, session=session, offset=len(got), size=239, replies=64)
            for op, _, ofs, chunk, _ in chunks:
                assert op == 128 and ofs == len(got)
                got += chunk
        assert ftp.request(1, session=session)[0][0] == 128
        return bytes(got)

    general_xz = download(uri.removeprefix("mftp://"))
    assert zlib.crc32(general_xz) == crc
    general = json.loads(lzma.decompress(general_xz))
    (entry,) = [t for t in general["metadataTypes"] if t["type"] == 1]  # COMP_METADATA_TYPE_PARAMETER
    parameters_xz = download(entry["uri"].removeprefix("mftp://"))
    assert zlib.crc32(parameters_xz) == entry["fileCrc"]
    parameters = {p["name"]: p for p in json.loads(lzma.decompress(parameters_xz))["parameters"]}
    assert set(parameters) == {s.name for s in PARAMS}
    hover = parameters["MPC_THR_HOVER"]
    assert hover["type"] == "Float" and hover["shortDesc"]
    assert hover["min"] <= hover["default"] <= hover["max"]
    assert parameters["SYS_FAILURE_EN"]["type"] == "Int32"
    ((op, _, _, data, _),) = ftp.request(3, b"/etc/extras")
    assert op == 128 and b"Fparameters.json.xz" in data


def test_camera_frames_fail_as_injected_and_come_back(sitl_process, client_for):
    from skytrack.ground.zenoh_io import ZenohConfig
    from skytrack.probe import probe
    from skytrack.sim.faults import CAMERA_UNIT

    sitl, gcs = _gcs(sitl_process, client_for, speed=1.0)
    zenoh = ZenohConfig(connect=[sitl.zenoh])
    inject = M.MAV_CMD_INJECT_FAILURE
    assert gcs.command(inject, CAMERA_UNIT, M.FAILURE_TYPE_OFF, 0) == DENIED  # SYS_FAILURE_EN is 0
    assert _param_set(gcs, "SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32) is not None
    assert probe(zenoh, 1.5)["frames"] >= 30  # the camera's 30 Hz before the failure

    assert gcs.command(inject, CAMERA_UNIT, M.FAILURE_TYPE_OFF, 0) == ACCEPTED
    assert probe(zenoh, 1.5, wait_first_s=2.0)["frames"] == 0
    assert gcs.command(inject, CAMERA_UNIT, M.FAILURE_TYPE_SLOW, 0) == ACCEPTED
    slow = probe(zenoh, 2.0)
    assert abs(slow["rate_sim_hz"] - 30 / 4) < 0.5, slow
    assert gcs.command(inject, CAMERA_UNIT, M.FAILURE_TYPE_GARBAGE, 0) == ACCEPTED
    noise = probe(zenoh, 1.0)
    assert abs(noise["mean_pixel"] - 127.5) < 3, noise  # uniform noise, not the city
    assert gcs.command(inject, CAMERA_UNIT, M.FAILURE_TYPE_WRONG, 0) == 3  # UNSUPPORTED
    assert gcs.command(inject, CAMERA_UNIT, M.FAILURE_TYPE_OK, 0) == ACCEPTED
    back = probe(zenoh, 1.5)
    assert abs(back["rate_sim_hz"] - 30.0) < 0.5 and abs(back["mean_pixel"] - 127.5) > 3, back
    assert any("camera frames slow" in t for t in gcs.statustexts), gcs.statustexts[-5:]
