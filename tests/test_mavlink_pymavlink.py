"""pymavlink clients against a real `skytrack sitl` process over loopback.

Parameters, missions, mode changes, every failsafe, the link layout, and the
.tlog. The SITL runs at 4x real time where only sim time matters.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import time

from pymavlink import mavutil

from tests.conftest import wait_until

M = mavutil.mavlink
NAN = float("nan")
AUTO, POSCTL, OFFBOARD = 4, 3, 6
TAKEOFF, LOITER, MISSION, RTL, LAND = 2, 3, 4, 5, 6
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3


def _gcs(sitl_process, client_for, speed=4.0, env=None):
    sitl = sitl_process(speed=speed, env=env)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    return sitl, gcs


def _param_set(gcs, name: str, value: float, ptype: int):
    wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if ptype == M.MAV_PARAM_TYPE_INT32 else value
    gcs.mav.param_set_send(1, 1, name.encode(), wire, ptype)
    return gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == name)


def _decode(msg) -> float:
    if msg.param_type == M.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
    return msg.param_value


def _takeoff(gcs, alt: float = 5.0):
    assert _param_set(gcs, "MIS_TAKEOFF_ALT", alt, M.MAV_PARAM_TYPE_REAL32) is not None
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert (
        gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
        == ACCEPTED
    )
    gcs.wait_for(lambda m: m.z < -(alt - 0.3), 30, "takeoff")
    gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 24) & 0xFF == LOITER,
        10,
        "hold after takeoff",
        "HEARTBEAT",
    )


def _start_offboard(gcs):
    """Stream a few hover setpoints first, as PX4 requires, then switch to OFFBOARD."""
    for _ in range(5):
        gcs.velocity_setpoint(0, 0, 0)
        time.sleep(0.05)
    assert gcs.set_mode(OFFBOARD) == ACCEPTED


def test_parameters_protocol_and_persistence(sitl_process, client_for):
    sitl, gcs = _gcs(sitl_process, client_for)
    gcs.mav.param_request_list_send(1, 1)
    seen = {}
    end = time.monotonic() + 10
    while time.monotonic() < end:
        m = gcs.recv("PARAM_VALUE", 2.0)
        if m is None:
            break
        seen[m.param_index] = m
        if len(seen) == m.param_count:
            break
    count = next(iter(seen.values())).param_count
    assert len(seen) == count > 40
    names = {m.param_id: m for m in seen.values()}
    # PX4's byte-wise encoding of integers: the float field carries the int32's bytes
    assert (
        names["SYS_AUTOSTART"].param_type == M.MAV_PARAM_TYPE_INT32
        and _decode(names["SYS_AUTOSTART"]) == 4001
    )
    assert abs(names["MIS_TAKEOFF_ALT"].param_value - 2.5) < 1e-6

    assert _decode(_param_set(gcs, "COM_OBL_RC_ACT", 3, M.MAV_PARAM_TYPE_INT32)) == 3
    assert abs(_param_set(gcs, "MIS_TAKEOFF_ALT", 7.5, M.MAV_PARAM_TYPE_REAL32).param_value - 7.5) < 1e-6
    # refused: out of range, wrong type, unknown: the unchanged value (or nothing) comes back
    assert _param_set(gcs, "MIS_TAKEOFF_ALT", 1e9, M.MAV_PARAM_TYPE_REAL32).param_value == 7.5
    assert _param_set(gcs, "MIS_TAKEOFF_ALT", float("nan"), M.MAV_PARAM_TYPE_REAL32).param_value == 7.5
    assert _param_set(gcs, "MIS_TAKEOFF_ALT", 9, M.MAV_PARAM_TYPE_INT32).param_value == 7.5
    assert _param_set(gcs, "NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32) is None
    gcs.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    assert gcs.recv("PARAM_VALUE", 1.0) is None
    assert any("unknown param" in t for t in gcs.statustexts)

    # parameters survive a restart
    sitl.stop()
    gcs.close()
    sitl.start()
    gcs2 = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs2.wait_ready()
    gcs2.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    assert abs(gcs2.recv("PARAM_VALUE", 3.0).param_value - 7.5) < 1e-6
    gcs2.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
    assert _decode(gcs2.recv("PARAM_VALUE", 3.0)) == 3


def test_mode_changes_and_refusals(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for)
    assert gcs.set_mode(OFFBOARD) == TEMP_REJECTED  # no setpoints have streamed
    assert gcs.set_mode(AUTO, MISSION) == TEMP_REJECTED  # no mission
    assert gcs.set_mode(1) == TEMP_REJECTED  # Manual: no manual control input, as PX4 without RC
    assert gcs.set_mode(8) == UNSUPPORTED  # Rattitude (legacy) is not emulated
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 0, AUTO, LOITER) == DENIED  # custom-mode flag missing
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF) == TEMP_REJECTED  # disarmed
    assert gcs.command(42424) == UNSUPPORTED  # unknown command
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 7) == DENIED  # nonsense param
    _takeoff(gcs)
    for main, sub in ((POSCTL, 0), (AUTO, LOITER), (AUTO, RTL), (AUTO, LOITER)):
        assert gcs.set_mode(main, sub) == ACCEPTED
        want = main << 16 | sub << 24
        gcs.wait_for(
            lambda m, want=want: m.get_srcComponent() == 1 and m.custom_mode == want,
            3,
            f"mode {main}/{sub}",
            "HEARTBEAT",
        )
    _start_offboard(gcs)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == TEMP_REJECTED  # no disarm in the air
    assert gcs.set_mode(AUTO, LAND) == ACCEPTED
    gcs.wait_for(
        lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and m.get_srcComponent() == 1,
        40,
        "auto-disarm after landing",
        "HEARTBEAT",
    )


def test_offboard_loss_failsafe_holds_and_says_so(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=2.0)
    _takeoff(gcs)
    _start_offboard(gcs)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        gcs.velocity_setpoint(1.0, 0, 0)
        gcs.recv(timeout=0.05)
    stopped = time.monotonic()
    hb = gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and m.custom_mode == (AUTO << 16 | LOITER << 24),
        5,
        "hold after offboard loss",
        "HEARTBEAT",
    )
    # COM_OF_LOSS_T is 1 s of sim time = 0.5 s of wall time at 2x (plus a heartbeat period)
    assert time.monotonic() - stopped < 0.5 + 1.0 + 0.5
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert gcs.recv("STATUSTEXT", 3, cond=lambda m: "offboard" in m.text.lower()) or any(
        "offboard" in t.lower() for t in gcs.statustexts
    )
    # still flying: holding altitude
    pos = gcs.recv("LOCAL_POSITION_NED", 3)
    assert pos.z < -4.0


def test_geofence_breach_triggers_action(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for)
    _param_set(gcs, "GF_MAX_HOR_DIST", 8.0, M.MAV_PARAM_TYPE_REAL32)
    _param_set(gcs, "GF_ACTION", 3, M.MAV_PARAM_TYPE_INT32)  # Return
    _takeoff(gcs)
    _start_offboard(gcs)
    t0 = time.monotonic()
    mode = None
    while time.monotonic() - t0 < 15:
        gcs.velocity_setpoint(3.0, 0, 0)
        hb = gcs.recv("HEARTBEAT", 0.1, cond=lambda m: m.get_srcComponent() == 1)
        if hb and hb.custom_mode == (AUTO << 16 | RTL << 24):
            mode = "RTL"
            break
    assert mode == "RTL", gcs.statustexts
    assert any("Geofence" in t for t in gcs.statustexts)
    # it flies back inside the fence
    gcs.wait_for(lambda m: (m.x**2 + m.y**2) ** 0.5 < 3.0, 30, "return inside the fence")


def test_battery_failsafes_and_prearm(sitl_process, client_for):
    # A tiny pack: hover draws ~15 A, so 100 mAh drains about 4 %/s.
    env = {
        "SKYTRACK_VEHICLE__BATTERY__CAPACITY_MAH": "100",
        "SKYTRACK_VEHICLE__BATTERY__INITIAL_CHARGE": "0.4",
    }
    _, gcs = _gcs(sitl_process, client_for, env=env)
    _takeoff(gcs, 3.0)
    hb = gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and m.custom_mode == (AUTO << 16 | RTL << 24),
        60,
        "RTL at critical battery",
        "HEARTBEAT",
    )
    assert hb is not None
    assert any("Low battery" in t for t in gcs.statustexts)
    assert any("Critical battery" in t for t in gcs.statustexts)
    gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        60,
        "landed and disarmed",
        "HEARTBEAT",
    )
    # and the low pack may not be armed again
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == TEMP_REJECTED
    assert any(
        "Arming denied" in t for t in gcs.statustexts + [m.text for m in [gcs.recv("STATUSTEXT", 2)] if m]
    )


def test_no_arming_in_the_air_and_force_disarm(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for, speed=1.0)
    _takeoff(gcs, 8.0)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == ACCEPTED  # force: motors stop
    gcs.wait_for(lambda m: m.vz > 1.0, 3, "falling")
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == TEMP_REJECTED
    assert any(
        "not landed" in t for t in gcs.statustexts + [m.text for m in [gcs.recv("STATUSTEXT", 1)] if m]
    )


def _upload(gcs, items, mission_type=0):
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 5.0)
        assert msg is not None, "mission upload stalled"
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        it = items[msg.seq]
        gcs.mav.mission_item_int_send(1, 1, msg.seq, *it, mission_type)


def _item(home, command, dn=0.0, de=0.0, alt=5.0, p1=0.0, p2=0.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    lat = home.latitude + int(dn / 111_200 * 1e7)
    lon = home.longitude + int(de / 75_300 * 1e7)
    return (frame, command, 0, 1, p1, p2, 0.0, float("nan"), lat, lon, alt)


def test_mission_upload_download_clear_and_fly(sitl_process, client_for):
    _, gcs = _gcs(sitl_process, client_for)
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 5)
    mission = M.MAV_FRAME_MISSION
    items = [
        _item(home, M.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        # payload items as MAVSDK's mission plugin writes them: the gimbal up to -20 deg (from -60), a photo
        (mission, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, 1, -20.0, 0.0, NAN, NAN, 0, 0, 0.0),
        (mission, M.MAV_CMD_IMAGE_START_CAPTURE, 0, 1, 0.0, 0.0, 1.0, 0.0, 0, 0, NAN),
        _item(home, M.MAV_CMD_NAV_WAYPOINT, dn=15.0, alt=6.0, p1=1.0),
        _item(home, M.MAV_CMD_NAV_LOITER_TIME, dn=15.0, de=10.0, alt=6.0, p1=2.0),
        _item(home, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION, alt=0.0),
    ]
    # refusals first: an unsupported command and a bad latitude
    bad = [_item(home, M.MAV_CMD_NAV_WAYPOINT), (M.MAV_FRAME_MISSION, 31337, 0, 1, 0, 0, 0, 0, 0, 0, 0.0)]
    assert _upload(gcs, bad) == M.MAV_MISSION_UNSUPPORTED
    bad = [
        (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 95 * 10**7, 0, 5.0)
    ]
    assert _upload(gcs, bad) == M.MAV_MISSION_INVALID_PARAM5_X
    assert _upload(gcs, items) == M.MAV_MISSION_ACCEPTED

    gcs.mav.mission_request_list_send(1, 1, 0)
    count = gcs.recv("MISSION_COUNT", 3)
    assert count.count == len(items)
    for seq in range(count.count):
        gcs.mav.mission_request_int_send(1, 1, seq, 0)
        got = gcs.recv("MISSION_ITEM_INT", 3, cond=lambda m, seq=seq: m.seq == seq)
        assert (got.command, got.x, got.y) == (items[seq][1], items[seq][8], items[seq][9])
    gcs.mav.mission_ack_send(1, 1, 0, 0)

    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == ACCEPTED
    reached = set()
    end = time.monotonic() + 90
    disarmed = False
    highest_pitch = -90.0
    while time.monotonic() < end and not disarmed:
        m = gcs.recv(
            ["MISSION_ITEM_REACHED", "HEARTBEAT", "MISSION_CURRENT", "GIMBAL_DEVICE_ATTITUDE_STATUS"], 1.0
        )
        if m is None:
            continue
        if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            w, x, y, z = m.q
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
            highest_pitch = max(highest_pitch, pitch)
        if m.get_type() == "MISSION_ITEM_REACHED":
            reached.add(m.seq)
        if (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and reached
            and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        ):
            disarmed = True
    assert {0, 1, 2, 3, 4} <= reached, (reached, gcs.statustexts[-5:])
    assert disarmed, gcs.statustexts[-5:]
    assert highest_pitch > -25.0  # the mission's gimbal item raised the camera

    gcs.mav.mission_clear_all_send(1, 1, 0)
    assert gcs.recv("MISSION_ACK", 3).type == M.MAV_MISSION_ACCEPTED
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.recv("MISSION_COUNT", 3).count == 0


def test_links_several_clients_message_interval_and_tlog(sitl_process, client_for):
    sitl, gcs = _gcs(sitl_process, client_for, speed=1.0)
    # a client connecting *to* the offboard port (Docker port publishing) and one over TCP
    out = client_for(f"udpout:127.0.0.1:{sitl.api_local}")
    out.wait_ready()
    tcp = client_for(f"tcp:127.0.0.1:{sitl.tcp_port}")
    assert tcp.recv("HEARTBEAT", 5) is not None
    assert gcs.recv("ATTITUDE", 3) is not None

    # SET_MESSAGE_INTERVAL: ATTITUDE to 50 Hz, then off; bad requests refused
    assert out.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20_000) == ACCEPTED
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < 2.0:
        if out.recv("ATTITUDE", 0.5):
            n += 1
    assert 70 <= n <= 110, n
    assert out.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == ACCEPTED
    # what was in flight drains away; then a whole second passes without one
    wait_until(lambda: out.recv("ATTITUDE", 0.3) is None, 5, "ATTITUDE to stop")
    assert out.recv("ATTITUDE", 1.0) is None
    assert out.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == UNSUPPORTED
    assert out.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -50) == DENIED
    assert out.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
    ver = out.last.get("AUTOPILOT_VERSION") or out.recv("AUTOPILOT_VERSION", 2)
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert out.command(M.MAV_CMD_REQUEST_MESSAGE, 12345) == UNSUPPORTED

    # a message for another component (the camera) is forwarded, not acted on or acked here
    gcs.mav.command_long_send(1, 100, M.MAV_CMD_CAMERA_TRACK_POINT, 0, 0.5, 0.5, 0.01, 0, 0, 0, 0)
    fwd = out.recv("COMMAND_LONG", 2)
    assert fwd is not None and fwd.target_component == 100
    assert gcs.recv("COMMAND_ACK", 0.5, cond=lambda m: m.command == M.MAV_CMD_CAMERA_TRACK_POINT) is None

    # SIGTERM flushes a complete .tlog that pymavlink and mavlogdump read
    assert sitl.stop() == 0
    (log,) = sitl.tlogs()
    reader = mavutil.mavlink_connection(str(log), dialect="common")
    types = set()
    while (m := reader.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "COMMAND_LONG", "COMMAND_ACK", "AUTOPILOT_VERSION"} <= types
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT", str(log)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert dump.returncode == 0 and "HEARTBEAT" in dump.stdout


def test_tcp_clients_that_vanish_never_take_the_sitl_down(sitl_process, client_for):
    """Healthchecks and crashed ground stations: connect, read a little, reset or close; over and over."""
    import socket
    import struct

    sitl, gcs = _gcs(sitl_process, client_for, speed=1.0)
    for i in range(40):
        s = socket.create_connection(("127.0.0.1", sitl.tcp_port), timeout=2)
        s.recv(64)  # the SITL is streaming to us
        if i % 2:  # RST instead of FIN: the next send to it fails with ECONNRESET / EPIPE
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        s.close()
        time.sleep(0.05)
    assert sitl.proc.poll() is None, sitl.log.read_text()[-2000:]
    tcp = client_for(f"tcp:127.0.0.1:{sitl.tcp_port}")
    assert tcp.recv("HEARTBEAT", 5) is not None
    gcs.drain()
    assert gcs.recv("HEARTBEAT", 3) is not None
    # the container healthcheck: ready to arm, over TCP
    health = subprocess.run(
        [sys.executable, "-m", "skytrack", "health", "sitl", "--url", f"tcp:127.0.0.1:{sitl.tcp_port}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert health.returncode == 0 and "ready to arm" in health.stdout, health.stdout + health.stderr
