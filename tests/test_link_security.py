"""Probed as an attacker on the network would: what the SITL binds, who it answers, what it refuses, and
that a terminated flight ends in a wreck on the ground with the simulator still answering."""

from __future__ import annotations

import math
import socket
import struct
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.generator.mavcrc import x25crc

from tests.conftest import wait_until
from tests.test_mavlink_pymavlink import ACCEPTED, DENIED, UNSUPPORTED, _item, _param_set, _takeoff, _upload

M = mavutil.mavlink


def _bound(port: int, proto: str) -> set[str]:
    """The local addresses a port is bound to, read from /proc/net/{udp,tcp}."""
    found = set()
    for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
        local = line.split()[1]
        addr, p = local.split(":")
        if int(p, 16) == port:
            found.add(socket.inet_ntoa(struct.pack("<I", int(addr, 16))))
    return found


def _heartbeat_frame(seq: int = 0) -> bytes:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.seq = seq
    return mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)


def _unknown_frame(msgid: int = 60000) -> bytes:
    """A well-formed MAVLink 2 frame of an id the dialect does not know (its CRC can't be checked)."""
    payload = b"\x01\x02\x03\x04"
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 7, 255, 190, msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([0]))
    return header + payload + struct.pack("<H", crc.crc)


def _said(gcs, text: str) -> bool:
    gcs.recv("STATUSTEXT", 0.3)  # records what arrives
    return any(text in t for t in gcs.statustexts)


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def _pending(s: socket.socket) -> int:
    """Bytes queued on s now, read without waiting."""
    got = 0
    s.setblocking(False)
    try:
        while True:
            try:
                got += len(s.recv(65535))
            except BlockingIOError:
                return got
    finally:
        s.settimeout(0.2)


def _received(s: socket.socket, seconds: float) -> int:
    """Bytes that arrive on s within `seconds`."""
    end, got = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        try:
            got += len(s.recv(65535))
        except TimeoutError:
            pass
    return got


def test_natively_every_port_binds_to_loopback(sitl_process, client_for):
    sitl = sitl_process(speed=1.0)
    client_for(f"udpin:127.0.0.1:{sitl.gcs_port}").wait_ready()
    for port in (sitl.gcs_local, sitl.api_local, sitl.onboard_local):
        assert _bound(port, "udp") == {"127.0.0.1"}, port
    assert _bound(sitl.tcp_port, "tcp") == {"127.0.0.1"}


def test_a_stranger_gets_nothing_back_until_it_sends_a_valid_message(sitl_process, client_for):
    sitl = sitl_process(speed=1.0)
    client_for(f"udpin:127.0.0.1:{sitl.gcs_port}").wait_ready()
    target = ("127.0.0.1", sitl.api_local)
    s = _udp()
    try:
        s.sendto(b"\xfd\x09garbage that looks like nothing", target)
        s.sendto(_unknown_frame(), target)
        assert _received(s, 2.0) == 0  # no amplification: nothing goes to an address nobody checked
        s.sendto(_heartbeat_frame(), target)
        assert _received(s, 2.0) > 1000  # a valid HEARTBEAT: now it is a peer, and telemetry flows
    finally:
        s.close()


def test_the_peer_table_is_capped_and_the_quietest_peer_goes(sitl_process, client_for):
    from skytrack.service.links import MAX_PEERS

    sitl = sitl_process(speed=1.0)
    client_for(f"udpin:127.0.0.1:{sitl.gcs_port}").wait_ready()
    target = ("127.0.0.1", sitl.api_local)
    socks = [_udp() for _ in range(MAX_PEERS + 4)]
    try:
        for s in socks:
            s.sendto(_heartbeat_frame(), target)
            time.sleep(0.02)  # in order: the first ones are the quietest when the last arrive
        time.sleep(0.5)
        for s in socks:
            _pending(s)  # what was sent before the last admissions
        time.sleep(1.0)  # the kernel's buffers collect a second of telemetry for every socket at once
        counts = [_pending(s) for s in socks]
        served = [i for i, n in enumerate(counts) if n > 0]
        assert len(served) <= MAX_PEERS, served
        assert set(range(4, MAX_PEERS + 4)) <= set(served)  # the newest are kept
    finally:
        for s in socks:
            s.close()


def test_unknown_ids_are_dropped_not_forwarded(sitl_process, client_for):
    sitl = sitl_process(speed=1.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    tcp = socket.create_connection(("127.0.0.1", sitl.tcp_port), timeout=2)
    tcp.settimeout(0.2)
    sender = _udp()
    try:
        sender.sendto(_heartbeat_frame(), ("127.0.0.1", sitl.api_local))  # a peer, whose frames get forwarded
        unknown = _unknown_frame()
        for _ in range(50):
            sender.sendto(unknown, ("127.0.0.1", sitl.api_local))
        end, seen = time.monotonic() + 2.0, b""
        while time.monotonic() < end:
            try:
                seen += tcp.recv(65535)
            except TimeoutError:
                pass
        assert seen and unknown not in seen  # telemetry reached the TCP client; the unknown frames did not
    finally:
        tcp.close()
        sender.close()
    sitl.stop()
    log = b"".join(p.read_bytes() for p in sitl.tlogs())
    assert unknown not in log  # nor the flight log


def test_nonsense_coordinates_are_refused(sitl_process, client_for):
    sitl = sitl_process(speed=4.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    _takeoff(gcs, 5.0)
    assert gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, float("nan"), 1e30, 1e30, 1e30) == DENIED
    assert gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, float("nan"), 47.4, 8.5, 1e30) == DENIED
    here = gcs.recv("LOCAL_POSITION_NED", 3)
    # an offboard position a world away is dropped with a (rate-limited) STATUSTEXT, the vehicle holds
    position_only = 0b1101_1111_1000
    far = (1e30, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, position_only, *far)
    wait_until(lambda: _said(gcs, "out of range"), 5, "the setpoint's refusal")
    now = gcs.recv("LOCAL_POSITION_NED", 3)
    assert math.hypot(now.x - here.x, now.y - here.y) < 1.0


def test_a_mission_or_a_takeoff_out_of_range_is_refused_before_it_flies(sitl_process, client_for):
    sitl = sitl_process(speed=4.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 5)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    nan = float("nan")
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, home.altitude / 1000 + 5e4) == DENIED
    far = [_item(home, M.MAV_CMD_NAV_WAYPOINT, dn=50_000.0, alt=10.0)]  # valid coordinates, 50 km away
    assert _upload(gcs, far) == M.MAV_MISSION_ACCEPTED  # (stored, as PX4 stores it) ...
    assert gcs.command(M.MAV_CMD_MISSION_START) == DENIED  # ... but never flown
    wait_until(lambda: _said(gcs, "Mission rejected: item 0 is 50 km from home"), 15, "the refusal's text")
    high = [_item(home, M.MAV_CMD_NAV_WAYPOINT, dn=10.0, alt=5_000.0)]
    assert _upload(gcs, high) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(M.MAV_CMD_MISSION_START) == DENIED
    hb = gcs.recv("HEARTBEAT", 3, cond=lambda m: m.get_srcComponent() == 1)
    assert (hb.custom_mode >> 16) & 0xFF != 4 or (hb.custom_mode >> 24) & 0xFF != 4  # not in AUTO.MISSION


def test_flight_termination_is_behind_its_circuit_breaker_and_ends_in_a_wreck_not_a_dead_simulator(
    sitl_process, client_for
):
    sitl = sitl_process(speed=4.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    _takeoff(gcs, 20.0)
    assert gcs.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1) == DENIED  # CBRK_FLIGHTTERM 121212: PX4's default
    assert _param_set(gcs, "CBRK_FLIGHTTERM", 0, M.MAV_PARAM_TYPE_INT32) is not None
    assert gcs.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1) == ACCEPTED
    # it falls, hits the ground hard and lies there; the simulator keeps flying its clock and answering
    wait_until(lambda: _said(gcs, "Crash detected"), 60, "the crash report")
    start = gcs.recv("HEARTBEAT", 3, cond=lambda m: m.get_srcComponent() == 1)
    assert start.system_status == M.MAV_STATE_EMERGENCY
    end = time.monotonic() + 10.0
    while time.monotonic() < end:  # 40 s of sim time after the crash: every stream still decodes, finite
        m = gcs.recv(["LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"], 2)
        assert m is not None, "telemetry stopped after the crash"
        assert all(math.isfinite(v) for v in m.to_dict().values() if isinstance(v, float)), m
    assert sitl.proc.poll() is None, sitl.log.read_text()[-2000:]
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != ACCEPTED  # a wreck does not arm


def test_the_viewer_serves_new_clients_while_hundreds_of_requests_hang():
    """300 connections that never finish their request (slowloris) hold no thread each: a real client is
    still answered, and the closed ones leave nothing in the log."""
    import urllib.request

    from skytrack.ground.zenoh_io import ZenohConfig
    from skytrack.viewer import Viewer, serve
    from tests.conftest import free_tcp_port

    viewer = Viewer(ZenohConfig(multicast_scouting=False))
    port = free_tcp_port()
    server = serve(viewer, "127.0.0.1", port)
    hanging = []
    try:
        for _ in range(300):
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.sendall(b"GET /stats HTTP/1.1\r\nHost: x\r\n")  # and never the blank line that ends it
            hanging.append(s)
        start = time.monotonic()
        body = urllib.request.urlopen(f"http://127.0.0.1:{port}/stats", timeout=5).read()
        assert b"frames_received" in body and time.monotonic() - start < 5
        for s in hanging[:150]:
            s.close()  # clients that vanish mid-request
        assert (
            b"frames_received" in urllib.request.urlopen(f"http://127.0.0.1:{port}/stats", timeout=5).read()
        )
    finally:
        for s in hanging:
            s.close()
        server.shutdown()
        viewer.close()


def test_failures_injected_behind_sys_failure_en_a_drained_battery_lands_a_dead_motor_wrecks(
    sitl_process, client_for
):
    """PX4's failure injection: refused until SYS_FAILURE_EN is 1; an empty battery brings the vehicle
    down by the battery failsafe; a stopped motor brings it down hard, a wreck; the simulator answers
    throughout."""
    sitl = sitl_process(speed=4.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    inject = M.MAV_CMD_INJECT_FAILURE
    battery, motor, off, ok = (
        M.FAILURE_UNIT_SYSTEM_BATTERY,
        M.FAILURE_UNIT_SYSTEM_MOTOR,
        M.FAILURE_TYPE_OFF,
        M.FAILURE_TYPE_OK,
    )
    assert gcs.command(inject, battery, off, 0) == DENIED  # SYS_FAILURE_EN 0: PX4's default
    assert _param_set(gcs, "SYS_FAILURE_EN", 1, M.MAV_PARAM_TYPE_INT32) is not None
    assert gcs.command(inject, M.FAILURE_UNIT_SENSOR_AIRSPEED, off, 0) == UNSUPPORTED
    assert gcs.command(inject, motor, off, 9) == DENIED  # a quadcopter has motors 1..4
    _takeoff(gcs, 15.0)
    assert gcs.command(inject, battery, off, 0) == ACCEPTED
    status = gcs.recv("BATTERY_STATUS", 5)
    assert status.battery_remaining == 0
    wait_until(lambda: _said(gcs, "Emergency battery"), 20, "the battery failsafe")
    gcs.wait_for(lambda m: m.z > -0.5, 60, "the landing the failsafe commands")
    gcs.wait_for(
        lambda m: m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        30,
        "the disarm after landing",
        types="HEARTBEAT",
    )
    assert gcs.command(inject, battery, ok, 0) == ACCEPTED
    # the restored reading reaches the autopilot at its next step, and the ground station by BATTERY_STATUS:
    # an arm sent before it is rightly refused (one loaded run did: "Arming denied: low battery (0%)")
    gcs.wait_for(lambda m: m.battery_remaining > 15, 10, "the battery reading back", types="BATTERY_STATUS")
    _takeoff(gcs, 15.0)
    assert gcs.command(inject, motor, off, 1) == ACCEPTED
    wait_until(lambda: _said(gcs, "Crash detected"), 60, "the fall of a quadcopter with a dead motor")
    end = time.monotonic() + 5.0
    while time.monotonic() < end:  # the wreck's telemetry keeps coming, every value finite
        m = gcs.recv(["LOCAL_POSITION_NED", "ATTITUDE", "BATTERY_STATUS"], 2)
        assert m is not None, "telemetry stopped after the crash"
        assert all(math.isfinite(v) for v in m.to_dict().values() if isinstance(v, float)), m
    assert sitl.proc.poll() is None, sitl.log.read_text()[-2000:]
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED  # still answering commands
