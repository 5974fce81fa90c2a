"""Shared fixtures: a real `skytrack sitl` process on free loopback ports, and a pymavlink client."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")  # pymavlink clients speak MAVLink 2, as the SITL does
from pymavlink import mavutil  # noqa: E402

from skytrack.service.config import SitlConfig
from skytrack.service.sitl import Sitl
from skytrack.truth import TruthWatch  # noqa: F401  (tests import it from here)

REPO = Path(__file__).resolve().parents[1]

# Each test module's tier (pytest markers, registered in pyproject.toml): unit runs no sockets or processes;
# integration runs the project's processes and real peers on loopback; e2e the containers on the Docker engine
# or the browser; slow the long runs. `pytest -m unit` runs a tier; tests/run.sh runs all but slow.
TIERS = {
    "test_agent_frames": "unit",
    "test_agent_links": "integration",
    "test_boxdqn": "unit",
    "test_siamdqn": "unit",
    "test_camera": "unit",
    "test_closed_loop_compare": "unit",
    "test_colour_signature": "unit",
    "test_control_quality": "unit",
    "test_detector": "unit",
    "test_detector_check": "unit",
    "test_determinism": "unit",
    "test_flight_agent": "unit",
    "test_ground": "unit",
    "test_layers": "unit",
    "test_metrics": "unit",
    "test_refiner": "unit",
    "test_tracker_eval": "unit",
    "test_viewer": "unit",
    "test_wire_enums": "unit",
    "test_zenoh_security": "integration",
    "test_px4_requests": "integration",
    "test_instances": "integration",
    "test_video": "integration",
    "test_camera_source": "integration",
    "test_cli": "integration",
    "test_demo": "integration",
    "test_dqn": "integration",
    "test_endurance": "integration",
    "test_fuzz": "integration",
    "test_link_security": "integration",
    "test_live_agent": "integration",
    "test_mavlink_pymavlink": "integration",
    "test_mavproxy": "integration",
    "test_mavsdk": "integration",
    "test_mavsdk_examples": "integration",
    "test_params_store": "integration",
    "test_ray_training": "integration",
    "test_signing": "integration",
    "test_zenoh_camera": "integration",
    "test_compose": "e2e",
    "test_compose_fleet": "e2e",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        tier = TIERS.get(module)
        assert tier is not None, f"{module}: give it a tier in tests/conftest.py TIERS"
        if not any(item.iter_markers(name=t) for t in ("unit", "integration", "e2e", "slow")):
            item.add_marker(getattr(pytest.mark, tier))


def wait_until(predicate, deadline_s: float, what: str, every_s: float = 0.05):
    """Poll `predicate` until it returns something truthy (returned) or `deadline_s` passes (the test fails
    saying what it waited for, and the last value seen). The one way tests wait for something to happen."""
    end = time.monotonic() + deadline_s
    value = None
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= end:
            raise AssertionError(f"timed out after {deadline_s:g} s waiting for {what} (last: {value!r})")
        time.sleep(every_s)


# Every port handed out this session. A SITL sends to its remotes whether anyone listens or not, and the
# kernel hands a port nobody has bound out again: the same port twice (a SITL's gcs and api remotes, or a
# client's port and an earlier SITL's remote) doubles every message and reply the client reads, so a
# command's late duplicate ACK answers the next command. A port is never handed out twice.
_HANDED_OUT: set[tuple[int, int]] = set()


def _free_port(kind: int) -> int:
    while True:
        with closing(socket.socket(socket.AF_INET, kind)) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if (kind, port) not in _HANDED_OUT:
            _HANDED_OUT.add((kind, port))
            return port


def free_udp_port() -> int:
    return _free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    return _free_port(socket.SOCK_STREAM)


class SitlProcess:
    """`python -m skytrack sitl` on its own ports; stopped with SIGTERM like a user's Ctrl-C."""

    def __init__(
        self,
        tmp: Path,
        speed: float = 1.0,
        env: dict[str, str] | None = None,
        default_ports: bool = False,
        args: list[str] | None = None,
    ) -> None:
        self.tmp = tmp
        self.run_dir = tmp / "runs"
        self.params_file = tmp / "params.json"
        if default_ports:
            self.gcs_port, self.api_port, self.gcs_local, self.api_local, self.tcp_port = (
                14550,
                14540,
                18570,
                14580,
                5760,
            )
            self.onboard_port, self.onboard_local = 14030, 14280
        else:
            self.gcs_port, self.api_port = free_udp_port(), free_udp_port()
            self.gcs_local, self.api_local = free_udp_port(), free_udp_port()
            self.tcp_port = free_tcp_port()
            self.onboard_port, self.onboard_local = free_udp_port(), free_udp_port()
        self.speed = speed
        self.args = list(args or [])
        self.zenoh_port = free_tcp_port()
        self.zenoh = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc: subprocess.Popen | None = None
        self.log = tmp / "sitl.log"

    def start(self) -> SitlProcess:
        cmd = [
            sys.executable,
            "-m",
            "skytrack",
            "sitl",
            "--speed",
            str(self.speed),
            "--run-dir",
            str(self.run_dir),
            "--params-file",
            str(self.params_file),
            "--gcs-port",
            str(self.gcs_port),
            "--api-port",
            str(self.api_port),
            "--gcs-local-port",
            str(self.gcs_local),
            "--api-local-port",
            str(self.api_local),
            "--onboard-port",
            str(self.onboard_port),
            "--onboard-local-port",
            str(self.onboard_local),
            "--tcp-port",
            str(self.tcp_port),
            "--zenoh-listen",
            self.zenoh,
            "--no-multicast-scouting",
            *self.args,
        ]
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=self.env, stdout=open(self.log, "ab"), stderr=subprocess.STDOUT
        )
        return self

    def stop(self) -> int:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                return self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                return self.proc.wait()
        return self.proc.returncode if self.proc else 0

    def rss_mb(self) -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        return 0.0

    def probe(self, seconds: float = 3.0, *extra: str, background: bool = False):
        """`skytrack probe` in its own process, connected to this SITL's Zenoh endpoint."""
        cmd = [
            sys.executable,
            "-m",
            "skytrack",
            "probe",
            "--seconds",
            str(seconds),
            "--zenoh-connect",
            self.zenoh,
            "--no-multicast-scouting",
            *extra,
        ]
        if background:
            return subprocess.Popen(
                cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
            )
        out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=seconds + 60)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout.strip().splitlines()[-1])

    def tlogs(self) -> list[Path]:
        return sorted(self.run_dir.glob("*.tlog"))


class MavClient:
    """A pymavlink ground station with the few helpers the tests need."""

    def __init__(self, url: str, source_system: int = 255) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=190, dialect="common"
        )
        self.mav = self.conn.mav
        self.statustexts: list[str] = []
        self.last: dict[str, object] = {}  # the latest message of each type seen, skipped or not

    def close(self) -> None:
        self.conn.close()

    def recv(self, types: str | list[str] | None = None, timeout: float = 5.0, cond=None):
        """The next message of `types` satisfying cond, or None after timeout (records STATUSTEXT)."""
        end = time.monotonic() + timeout
        want = [types] if isinstance(types, str) else types
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            self.last[msg.get_type()] = msg
            if msg.get_type() == "STATUSTEXT":
                self.statustexts.append(msg.text)
            if want and msg.get_type() not in want:
                continue
            if cond is None or cond(msg):
                return msg
        return None

    def drain(self) -> None:
        """Read away what queued up while nobody read (it is stale; a full socket buffer drops new
        replies)."""
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            self.last[msg.get_type()] = msg
            if msg.get_type() == "STATUSTEXT":
                self.statustexts.append(msg.text)

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait_ready(self, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.heartbeat()
            if self.recv("HEARTBEAT", timeout=1.0) is not None:
                return
        raise TimeoutError("no HEARTBEAT from the SITL")

    def command(self, command: int, *params: float, timeout: float = 5.0, target_component: int = 1):
        self.drain()
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, target_component, command, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == command)
        return None if ack is None else ack.result

    def set_mode(self, main: int, sub: int = 0):
        return self.command(
            mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub
        )

    def mode(self, timeout: float = 3.0) -> tuple[int, int] | None:
        hb = self.recv("HEARTBEAT", timeout, cond=lambda m: m.get_srcComponent() == 1)
        if hb is None:
            return None
        return ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF)

    def wait_for(self, predicate, timeout: float, what: str, types: str | list[str] = "LOCAL_POSITION_NED"):
        msg = self.recv(types, timeout, cond=predicate)
        assert msg is not None, f"timed out waiting for {what}; statustexts: {self.statustexts[-5:]}"
        return msg

    def velocity_setpoint(
        self, vn: float, ve: float, vd: float, frame: int = 1, yaw_rate: float = 0.0
    ) -> None:
        mask = 0b0000_1101_1100_0111  # ignore position, acceleration and yaw; use velocity and yaw rate
        self.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, yaw_rate
        )


@pytest.fixture
def sitl_process(tmp_path):
    procs: list[SitlProcess] = []

    def start(
        speed: float = 1.0,
        env: dict[str, str] | None = None,
        default_ports: bool = False,
        args: list[str] | None = None,
    ) -> SitlProcess:
        p = SitlProcess(tmp_path, speed, env, default_ports, args).start()
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.stop()


@pytest.fixture
def client_for(request):
    clients: list[MavClient] = []

    def make(url: str) -> MavClient:
        c = MavClient(url)
        clients.append(c)
        return c

    yield make
    for c in clients:
        c.close()


def lockstep_sitl(**overrides) -> Sitl:
    """An in-process SITL without MAVLink or Zenoh (and without the camera unless asked)."""
    overrides.setdefault("camera", False)
    return Sitl(SitlConfig(params_file=None, **overrides), with_mavlink=False)
