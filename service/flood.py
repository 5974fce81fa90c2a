"""The endurance benchmarks: a flood of malformed MAVLink at a hovering vehicle, and a long soak.

`flood` throws frames at the SITL's offboard port over a real UDP socket while
the SITL runs in lockstep in this process, hovering at 5 m: random bytes,
frames with a bad CRC, truncated frames, lying lengths, ids the dialect does
not know, MAVLink 1 noise, and well-formed messages whose fields are random
(NaN, infinities, absurd values; the commanding ones among them are left out,
since a well-formed LAND is obeyed as it should be). Several frames share a
datagram, as on a radio link. It reports crashes (an exception out of the
simulator, or an error logged by a handler: both must be 0), how the memory
grew after warm-up, how far the vehicle drifted from its hover, and the
endpoint's counts.

`soak` flies `skytrack sitl` (a real process, camera off: rendering cannot
keep up with a 10x clock on 2 cores) for a long stretch of sim time at a
speed-up, a ground station flying an offboard velocity square all along, and
reports the SITL's memory growth and whether its flight
log is complete (readable to the end, no gap longer than a second).
"""

from __future__ import annotations

import logging
import math
import os
import signal
import socket
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from skytrack.service.config import MavlinkConfig, SitlConfig
from skytrack.service.modes import FlightMode
from skytrack.service.sitl import Sitl

M = mavlink
# messages that command the vehicle: a well-formed one is obeyed (as it should be), so a random one is not
# "malformed input" but a random order; the flood leaves them out
COMMANDING = {
    "COMMAND_LONG", "COMMAND_INT", "COMMAND_CANCEL", "SET_MODE", "PARAM_SET", "PARAM_EXT_SET",
    "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET",
    "MANUAL_CONTROL", "SETUP_SIGNING", "SET_HOME_POSITION", "SET_GPS_GLOBAL_ORIGIN", "FILE_TRANSFER_PROTOCOL",
    "MISSION_WRITE_PARTIAL_LIST", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
}  # fmt: skip
PX4_OFFBOARD = 6
KINDS = ("random", "bad_crc", "truncated", "lying_length", "unknown_id", "mavlink1_noise", "random_fields")


def _rss_mb(pid: int | None = None) -> float:
    status = Path(f"/proc/{pid or os.getpid()}/status").read_text()
    return next(int(line.split()[1]) / 1024 for line in status.splitlines() if line.startswith("VmRSS:"))


class _Frames:
    """Malformed frames, drawn by kind from one seeded generator."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.types = [
            (msgid, cls)
            for msgid, cls in sorted(M.mavlink_map.items())
            if cls.msgname not in COMMANDING and not cls.msgname.startswith("UNKNOWN")
        ]

    def _valid(self) -> bytes:
        """A well-formed frame of a known, non-commanding message, its fields random bytes."""
        msgid, cls = self.types[int(self.rng.integers(len(self.types)))]
        payload = self.rng.bytes(cls.unpacker.size)
        seq = int(self.rng.integers(256))
        header = struct.pack(
            "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 255, 190, msgid & 0xFFFF, msgid >> 16
        )
        crc = x25crc(header[1:] + payload)
        crc.accumulate(struct.pack("B", cls.crc_extra))
        return header + payload + struct.pack("<H", crc.crc)

    def draw(self) -> tuple[str, bytes]:
        kind = KINDS[int(self.rng.integers(len(KINDS)))]
        rng = self.rng
        if kind == "random":
            return kind, rng.bytes(int(rng.integers(1, 280)))
        if kind == "random_fields":
            return kind, self._valid()
        frame = bytearray(self._valid())
        if kind == "bad_crc":
            i = int(rng.integers(10, len(frame)))
            frame[i] ^= int(rng.integers(1, 256))
        elif kind == "truncated":
            frame = frame[: int(rng.integers(1, len(frame)))]
        elif kind == "lying_length":
            frame[1] = int(rng.integers(256))
        elif kind == "unknown_id":
            unknown = 40000 + int(rng.integers(20000))
            frame[7:10] = struct.pack("<I", unknown)[:3]
        elif kind == "mavlink1_noise":
            frame[0] = 0xFE
        return kind, bytes(frame)


class _ErrorCount(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.count = 0
        self.first: str | None = None

    def emit(self, record: logging.LogRecord) -> None:
        self.count += 1
        self.first = self.first or record.getMessage()


def flood(
    frames: int = 1_000_000, seed: int = 0, per_datagram: int = 8, datagrams_per_step: int = 25
) -> dict:
    """Throw `frames` malformed frames at a hovering SITL; see the module's docstring."""
    from skytrack.service.bench import _free_port

    port = _free_port(socket.SOCK_DGRAM)
    ports = {f: _free_port(socket.SOCK_DGRAM) for f in ("gcs_port", "gcs_local_port", "api_port")}
    ports |= {
        "onboard_port": _free_port(socket.SOCK_DGRAM),
        "onboard_local_port": _free_port(socket.SOCK_DGRAM),
    }
    cfg = SitlConfig(
        params_file=None, camera=False, mavlink=MavlinkConfig(api_local_port=port, tcp_port=0, **ports)
    )
    scratch = tempfile.TemporaryDirectory()
    sim = Sitl(cfg, tlog_path=Path(scratch.name) / "flood.tlog")
    errors = _ErrorCount()
    logging.getLogger("skytrack").addHandler(errors)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    ap = sim.autopilot
    crashed = None
    try:
        ap.arm()
        ap.params.set("MIS_TAKEOFF_ALT", 5.0)
        ap.takeoff()
        sim.step(250 * 8)
        hover = sim.vehicle.state().position
        gen = _Frames(seed)
        counts = dict.fromkeys(KINDS, 0)
        sent = 0
        drift_h = drift_v = 0.0
        rss_warm = None
        start = time.perf_counter()
        while sent < frames:
            for _ in range(datagrams_per_step):
                batch = []
                for _ in range(min(per_datagram, frames - sent)):
                    kind, frame = gen.draw()
                    counts[kind] += 1
                    batch.append(frame)
                    sent += 1
                if batch:
                    try:
                        sock.sendto(b"".join(batch), ("127.0.0.1", port))
                    except BlockingIOError:
                        pass
            try:
                sim.step(4)  # one autopilot step: the endpoint reads what arrived
            except Exception as exc:  # a crash: the benchmark reports it
                crashed = f"{type(exc).__name__}: {exc}"
                break
            while True:  # read away the telemetry the socket drew once a frame admitted it
                try:
                    sock.recv(65535)
                except (BlockingIOError, OSError):
                    break
            p = sim.vehicle.state().position
            drift_h = max(drift_h, math.hypot(p[0] - hover[0], p[1] - hover[1]))
            drift_v = max(drift_v, abs(p[2] - hover[2]))
            if rss_warm is None and sent >= frames // 10:
                rss_warm = _rss_mb()
        elapsed = time.perf_counter() - start
        rss_end = _rss_mb()
        s = sim.vehicle.state()
        return {
            "frames": sent,
            "by_kind": counts,
            "crashes": (1 if crashed else 0) + errors.count,
            "crash": crashed or errors.first,
            "rss_warm_mb": rss_warm or rss_end,
            "rss_end_mb": rss_end,
            "memory_growth_pct": 100.0 * (rss_end - (rss_warm or rss_end)) / (rss_warm or rss_end),
            "drift_horizontal_m": drift_h,
            "drift_vertical_m": drift_v,
            "still_holding": ap.armed and ap.mode is FlightMode.HOLD and -s.position[2] > 4.0,
            "sim_seconds": sim.time_s,
            "wall_seconds": elapsed,
            "frames_per_second": sent / elapsed,
            "endpoint": dict(sim.endpoint.stats) if sim.endpoint else {},
        }
    finally:
        logging.getLogger("skytrack").removeHandler(errors)
        sock.close()
        sim.close()
        scratch.cleanup()


def soak(sim_seconds: float = 3600.0, speed: float = 10.0, run_dir: Path = Path("runs/soak")) -> dict:
    """Fly `skytrack sitl` (camera off) for `sim_seconds` at `speed`; see the module's docstring."""
    from pymavlink import mavutil

    from skytrack.service.bench import _SitlProcess

    run_dir.mkdir(parents=True, exist_ok=True)
    for old in run_dir.glob("*.tlog"):
        old.unlink()
    # a battery that lasts the whole soak (the battery failsafe is tested elsewhere)
    sitl = _SitlProcess(
        run_dir,
        args=("--no-camera", "--speed", str(speed)),
        env={"SKYTRACK_VEHICLE__BATTERY__CAPACITY_MAH": str(10_000_000)},
    )
    proc = sitl.proc
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.gcs_port}", source_system=255, dialect="common")
    try:
        hb = conn.wait_heartbeat(timeout=60)
        if hb is None:
            raise RuntimeError("the SITL sent no heartbeat")

        def command(cmd_id: int, *params: float) -> None:
            p = list(params) + [0.0] * (7 - len(params))
            conn.mav.command_long_send(1, 1, cmd_id, 0, *p)

        command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
        t0 = time.monotonic()
        rss_warm = None
        last_sim = mode_asked = 0.0
        beats = offboard_beats = 0
        while last_sim < sim_seconds:
            msg = conn.recv_match(type=["ATTITUDE", "HEARTBEAT"], blocking=True, timeout=2.0)
            if msg is None:
                if proc.poll() is not None:
                    raise RuntimeError(f"the SITL exited with {proc.returncode} at t={last_sim:.0f} s")
                continue
            if msg.get_type() == "HEARTBEAT":
                conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                offboard = (msg.custom_mode >> 16) & 0xFF == PX4_OFFBOARD
                beats += 1
                offboard_beats += offboard
                if last_sim > 15.0 and not offboard and last_sim - mode_asked > 3.0:
                    mode_asked = last_sim  # after take-off, and again after any failsafe
                    command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_OFFBOARD)
                continue
            last_sim = msg.time_boot_ms / 1000.0
            if rss_warm is None and last_sim > 60.0:
                rss_warm = _rss_mb(proc.pid)
            vn, ve = [(2.0, 0.0), (0.0, 2.0), (-2.0, 0.0), (0.0, -2.0)][int(last_sim // 10) % 4]
            conn.mav.set_position_target_local_ned_send(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1101_1100_0111, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0
            )
        rss_end = _rss_mb(proc.pid)
        wall = time.monotonic() - t0
    finally:
        conn.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    log = sorted(run_dir.glob("*.tlog"))[-1]
    return {
        "sim_seconds": last_sim,
        "wall_seconds": wall,
        "speed_achieved": last_sim / wall,
        "offboard_pct": 100.0 * offboard_beats / max(beats, 1),
        "rss_warm_mb": rss_warm,
        "rss_end_mb": rss_end,
        "memory_growth_pct": 100.0 * (rss_end - rss_warm) / rss_warm,
        **check_flight_log(log),
    }


def check_flight_log(path: Path) -> dict:
    """Read a flight log to its end: messages, the sim time it covers, its longest gap, bad frames."""
    from pymavlink import mavutil

    reader = mavutil.mavlink_connection(str(path), dialect="common")
    n = bad = 0
    last = first = None
    gap = 0.0
    while (msg := reader.recv_match()) is not None:
        if msg.get_type() == "BAD_DATA":
            bad += 1
            continue
        n += 1
        if msg.get_type() == "ATTITUDE" and msg.get_srcSystem() == 1:
            t = msg.time_boot_ms / 1000.0
            if last is not None:
                gap = max(gap, t - last)
            first = t if first is None else first
            last = t
    return {
        "log": str(path),
        "log_messages": n,
        "log_bad_frames": bad,
        "log_covers_s": (last or 0.0) - (first or 0.0),
        "log_longest_gap_s": gap,
        "log_complete": bad == 0 and gap <= 1.0,
    }
