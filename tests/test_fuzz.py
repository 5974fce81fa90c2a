"""Bad input, hypothesis-driven: the autopilot keeps flying, refuses correctly, never crashes.

A real UDP socket sends to the SITL's offboard port while the SITL runs in
lockstep in this process, hovering at 5 m. Every packet is followed by a few
simulated milliseconds so that the endpoint has read and answered it.
"""

from __future__ import annotations

import logging
import math
import socket
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from skytrack.service.config import MavlinkConfig, SitlConfig
from skytrack.service.modes import FlightMode
from skytrack.service.params import PARAMS, ParamType
from skytrack.service.sitl import Sitl
from tests.conftest import free_udp_port

DESTRUCTIVE = {
    M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_DO_FLIGHTTERMINATION,
    M.MAV_CMD_DO_SET_MODE,
    M.MAV_CMD_DO_REPOSITION,
    M.MAV_CMD_MISSION_START,
    M.MAV_CMD_PREFLIGHT_STORAGE,
    M.MAV_CMD_DO_CHANGE_SPEED,
}
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


class Rig:
    def __init__(self, tmp) -> None:
        self.api_local = free_udp_port()
        cfg = SitlConfig(
            params_file=None,
            camera=False,  # this test is about MAVLink input
            mavlink=MavlinkConfig(
                gcs_port=free_udp_port(),
                gcs_local_port=free_udp_port(),
                api_port=free_udp_port(),
                api_local_port=self.api_local,
                tcp_port=0,
                onboard_port=free_udp_port(),
                onboard_local_port=free_udp_port(),
            ),
        )
        self.sim = Sitl(cfg, tlog_path=tmp / "fuzz.tlog")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        ap = self.sim.autopilot
        ap.arm()
        ap.params.set("MIS_TAKEOFF_ALT", 5.0)
        ap.takeoff()
        self.sim.step(250 * 8)
        assert ap.mode is FlightMode.HOLD and -ap.state.position[2] > 4.5

    def send(self, data: bytes, steps: int = 10) -> list:
        self.sock.sendto(data, ("127.0.0.1", self.api_local))
        self.sim.step(steps)
        out = []
        while True:
            try:
                raw = self.sock.recv(65535)
            except BlockingIOError:
                break
            out += self.parser.parse_buffer(raw) or []
        return out

    def pack(self, msg) -> bytes:
        return msg.pack(self.mav)

    def flying(self) -> bool:
        ap = self.sim.autopilot
        s = self.sim.vehicle.state()
        return ap.armed and -s.position[2] > 2.0 and all(math.isfinite(v) for v in s.position + s.velocity)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = Rig(tmp_path_factory.mktemp("fuzz"))
    yield r
    r.sim.close()


@pytest.fixture(autouse=True)
def no_handler_errors(caplog):
    with caplog.at_level(logging.ERROR, logger="skytrack"):
        yield
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR], "a handler raised"


@FUZZ
@given(st.binary(min_size=1, max_size=300))
def test_random_bytes(rig, data):
    rig.send(data, steps=5)
    assert rig.flying()


def _valid_frames():
    return st.sampled_from(
        [
            M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
            M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
            M.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1),
            M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, 0b110111000111, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            ),
        ]
    )


@FUZZ
@given(_valid_frames(), st.integers(0, 400), st.integers(0, 255))
def test_bad_crc_and_truncated_frames(rig, msg, where, value):
    frame = bytearray(rig.pack(msg))
    i = where % len(frame)
    corrupted = bytes(frame[:i]) + bytes([value ^ 0x5A]) + bytes(frame[i + 1 :])
    rig.send(corrupted, steps=2)
    rig.send(bytes(frame[: max(1, i)]), steps=2)  # truncated
    assert rig.flying()


@FUZZ
@given(st.integers(0x3000, 0xFFFFFF), st.binary(max_size=40))
def test_unknown_message_ids(rig, msgid, payload):
    # A well-formed MAVLink 2 frame whose id this dialect does not know.
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF, msgid >> 16)
    frame = header + payload + b"\x00\x00"
    rig.send(frame, steps=2)
    assert rig.flying()


finite_or_not = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 3.4e38, -3.4e38, 1e9]),
)


@FUZZ
@given(
    st.sampled_from([1, 7, 8, 9, 0, 12, 255]),
    st.integers(0, 0xFFFF),
    st.tuples(*[finite_or_not] * 11),
)
def test_offboard_setpoints_nan_inf_huge(rig, frame, mask, v):
    ap = rig.sim.autopilot
    sp = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *v)
    rig.send(rig.pack(sp), steps=3)
    if ap.offboard is not None:  # whatever was accepted is finite
        for vec in (ap.offboard.position, ap.offboard.velocity):
            assert vec is None or all(math.isfinite(x) for x in vec)
    s = rig.sim.vehicle.state()
    limit = ap.params["MPC_XY_VEL_MAX"] + 1.0
    assert math.hypot(s.velocity[0], s.velocity[1]) < limit
    if ap.mode is FlightMode.OFFBOARD:
        ap.set_mode(FlightMode.HOLD)
    assert rig.flying()


@FUZZ
@given(
    st.integers(0, 65535).filter(lambda c: c not in DESTRUCTIVE),
    st.tuples(*[finite_or_not] * 7),
    st.sampled_from([0, 1]),
)
def test_commands_with_out_of_range_params_are_acked(rig, command, params, target_comp):
    msg = M.MAVLink_command_long_message(1, target_comp, command, 0, *params)
    replies = rig.send(rig.pack(msg), steps=5)
    acks = [m for m in replies if m.get_type() == "COMMAND_ACK" and m.command == command]
    assert acks, f"no COMMAND_ACK for command {command}"
    assert acks[0].result in (0, 1, 2, 3, 4, 6)  # 6: CANCELLED, PX4's DO_LAND_START without a landing
    assert rig.flying()


names = st.one_of(
    st.sampled_from([p.name for p in PARAMS]),
    st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789", min_size=1, max_size=16),
)


@FUZZ
@given(names, finite_or_not, st.integers(0, 12))
def test_unknown_or_wrongly_typed_params(rig, name, value, ptype):
    specs = {p.name: p for p in PARAMS}
    spec = specs.get(name)
    if spec is not None and ptype == spec.type:
        ptype = ParamType.REAL32 if spec.type is ParamType.INT32 else ParamType.INT32  # always the wrong type
    before = {p.name: rig.sim.params[p.name] for p in PARAMS}
    msg = M.MAVLink_param_set_message(1, 1, name.encode(), value, ptype)
    replies = rig.send(rig.pack(msg), steps=3)
    assert {p.name: rig.sim.params[p.name] for p in PARAMS} == before
    if spec is not None:  # a known name answers with its unchanged value
        values = [m for m in replies if m.get_type() == "PARAM_VALUE" and m.param_id == name]
        assert values and values[0].param_type == spec.type
    assert rig.flying()
