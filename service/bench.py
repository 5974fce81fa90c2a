"""Benchmarks that print figures: lockstep speed, render rate, Zenoh latency, SITL CPU load."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

from skytrack.service.autopilot import OffboardFrame, OffboardSetpoint
from skytrack.service.config import SitlConfig
from skytrack.service.modes import FlightMode
from skytrack.service.sitl import Sitl


def realtime_factor(seconds: float = 60.0) -> dict[str, float]:
    """Fly a takeoff, then offboard velocity legs, in lockstep; time only the stepping."""
    sim = Sitl(SitlConfig(params_file=None, camera=False), with_mavlink=False)
    ap = sim.autopilot
    ap.arm()
    ap.takeoff()
    steps = int(seconds * sim.clock.rate_hz)
    leg = int(5 * sim.clock.rate_hz)
    start = time.perf_counter()
    for i in range(steps):
        if i > leg and i % leg == 0:
            v = 2.0 if (i // leg) % 2 else -2.0
            ap.set_offboard_setpoint(OffboardSetpoint(OffboardFrame.LOCAL_NED, velocity=(v, 0.0, 0.0)))
            if ap.mode is not FlightMode.OFFBOARD:
                ap.set_mode(FlightMode.OFFBOARD)
        elif ap.mode is FlightMode.OFFBOARD and i % 25 == 0:
            ap.set_offboard_setpoint(ap.offboard)
        sim.step()
    elapsed = time.perf_counter() - start
    return {"realtime_factor": seconds / elapsed, "us_per_step": elapsed / steps * 1e6}


def render_rate(frames: int = 600, scenario: str = "car-turns", noise: bool = True) -> dict[str, float]:
    """Frames per second of the renderer at the scenario's resolution, on one core.

    The camera follows the scenario's primary target from 30 m up and 30 m
    behind, as a tracking drone would, while the world moves at 30 Hz.
    """
    import cv2

    from skytrack.sim.camera import Gimbal, Renderer
    from skytrack.sim.scenario import load_scenario
    from skytrack.sim.world import World

    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    cv2.setNumThreads(1)
    sc = load_scenario(scenario)
    if not noise:
        sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"noise_std": 0.0})})
    world = World(sc)
    renderer = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
    gimbal = Gimbal(sc.camera)
    elapsed = 0.0
    for _ in range(frames):
        world.step(1 / 30)
        t = world.target_states()[0]
        pose = gimbal.pose((t.north - 30 * math.cos(t.yaw), t.east - 30 * math.sin(t.yaw), -30.0), t.yaw)
        start = time.perf_counter()
        renderer.render(pose, world.target_states())
        elapsed += time.perf_counter() - start
    return {
        "fps": frames / elapsed,
        "ms_per_frame": elapsed / frames * 1e3,
        "width": sc.camera.width,
        "height": sc.camera.height,
    }


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with closing(socket.socket(socket.AF_INET, kind)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _SitlProcess:
    """`skytrack sitl` in real time on private ports, for the process-level benchmarks."""

    def __init__(
        self,
        run_dir: Path,
        scenario: str = "car-turns",
        args: tuple[str, ...] = (),
        env: dict[str, str] | None = None,
    ) -> None:
        self.zenoh = f"tcp/127.0.0.1:{_free_port()}"
        self.gcs_port = _free_port(socket.SOCK_DGRAM)  # where the SITL sends ground-station traffic
        udp = ("gcs-local", "api", "api-local", "onboard", "onboard-local")
        ports = [arg for name in udp for arg in (f"--{name}-port", str(_free_port(socket.SOCK_DGRAM)))]
        cmd = [sys.executable, "-m", "skytrack", "sitl", "--scenario", scenario,
               "--run-dir", str(run_dir), "--params-file", str(run_dir / "params.json"),
               "--gcs-port", str(self.gcs_port), *ports, "--tcp-port", "0",
               "--zenoh-listen", self.zenoh, "--no-multicast-scouting", *args]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, **(env or {})}
        )

    def cpu_seconds(self) -> float:
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def client(self, command: str, *args: str) -> subprocess.Popen:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "skytrack",
                command,
                "--zenoh-connect",
                self.zenoh,
                "--no-multicast-scouting",
                *args,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=20)


def zenoh_latency(seconds: float = 20.0, run_dir: Path = Path("runs/bench")) -> dict:
    """Publish-to-receive latency of 640x480 raw frames between two processes on loopback."""
    run_dir.mkdir(parents=True, exist_ok=True)
    sitl = _SitlProcess(run_dir)
    try:
        out, _ = sitl.client("probe", "--seconds", str(seconds)).communicate(timeout=seconds + 90)
    finally:
        sitl.stop()
    return json.loads(out.strip().splitlines()[-1])


def sitl_cpu(seconds: float = 20.0, run_dir: Path = Path("runs/bench"), with_viewer: bool = True) -> dict:
    """CPU used by `skytrack sitl` in real time with the camera at 30 Hz and subscribers attached."""
    run_dir.mkdir(parents=True, exist_ok=True)
    sitl = _SitlProcess(run_dir)
    clients = []
    try:
        time.sleep(5.0)  # start-up (city, JSBSim) is not steady-state load
        clients.append(sitl.client("probe", "--seconds", str(seconds + 30)))
        if with_viewer:  # a JPEG subscriber makes the SITL encode the JPEG twin too
            clients.append(
                sitl.client(
                    "view",
                    "--port",
                    str(_free_port()),
                    "--host",
                    "127.0.0.1",
                    "--duration",
                    str(seconds + 30),
                )
            )
        time.sleep(3.0)
        c0, t0 = sitl.cpu_seconds(), time.monotonic()
        time.sleep(seconds)
        c1, t1 = sitl.cpu_seconds(), time.monotonic()
    finally:
        for c in clients:
            c.kill()
        sitl.stop()
    return {"cores": (c1 - c0) / (t1 - t0), "seconds": t1 - t0, "jpeg_twin": with_viewer}
