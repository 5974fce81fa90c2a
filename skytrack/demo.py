"""`skytrack demo`: the whole stack natively, following a car for a minute, with its metrics and a video.

Processes, as a user would start them: `skytrack sitl` (scenario `car-follow`,
PX4 SITL's ports), `skytrack agent` (the companion computer, on the SITL's
onboard link) and `skytrack view --record` (the annotated video). The demo then
plays the ground station with the MAVSDK scripts: take off to 20 m, select the
car (the rectangle an operator would draw on the video; here read from the
simulator's truth) and ask the agent to track it, follow it for `seconds`,
stop tracking and land. It measures what the camera saw against the truth and
prints: time in view, centre error, time to first loss, the agent's latency.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from skytrack.agent.policies import FLIGHT_DEFAULT_TRACKER, policy_entry
from skytrack.scripts.takeoff_hover import run as takeoff_hover
from skytrack.scripts.track import run as track
from skytrack.truth import TruthWatch


class _Proc:
    """A child process with its output kept in a log file (and the last lines in memory)."""

    def __init__(self, name: str, args: list[str], log: Path) -> None:
        self.name = name
        self.lines: list[str] = []
        self.log = open(log, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "skytrack", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in iter(self.proc.stdout.readline, ""):
            self.log.write(line)
            self.log.flush()
            self.lines = (self.lines + [line.rstrip()])[-50:]

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 20.0) -> int:
        if self.alive():
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(5)
        self.log.close()
        return self.proc.returncode


def _wait_ready(agent: _Proc, viewer: _Proc, status_file: Path, viewer_port: int, deadline_s: float = 180.0):
    """Fly only once the agent receives frames and the viewer answers: their start-up (imports, the
    tracker's weights) is a burst of CPU that, on a small machine, would otherwise land on the flight."""
    import urllib.request

    end = time.monotonic() + deadline_s
    agent_ok = viewer_ok = False
    while not (agent_ok and viewer_ok):
        for p in (agent, viewer):
            if not p.alive():
                raise RuntimeError(f"the {p.name} exited at start:\n" + "\n".join(p.lines[-10:]))
        if time.monotonic() > end:
            raise TimeoutError(f"the agent ({agent_ok}) and the viewer ({viewer_ok}) were not ready in time")
        try:
            agent_ok = agent_ok or json.loads(status_file.read_text()).get("frames", 0) > 0
        except (OSError, ValueError):
            pass
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{viewer_port}/", timeout=2):
                viewer_ok = True
        except OSError:
            pass
        time.sleep(0.2)


def run(
    run_dir: Path,
    seconds: float = 60.0,
    tracker: str = FLIGHT_DEFAULT_TRACKER,
    policy: str = "pid",
    viewer_port: int | None = None,
    scenario: str = "car-follow",
    instance: int = 0,
    signing_key: Path | None = None,
) -> dict:
    """The stack on PX4 SITL's ports, each moved by `instance` as PX4's `-i N` moves them (so that several
    demos, or test runs, share a machine); the viewer on 8080 + instance unless told otherwise. With
    `signing_key` every MAVLink link is signed with it: the SITL's, the agent's and the scripts'."""
    n = instance
    ports = {"gcs": 14550 + n, "gcs-local": 18570 + n, "api": 14540 + n, "api-local": 14580 + n,
             "onboard": 14030 + n, "onboard-local": 14280 + n, "tcp": 5760 + n}  # fmt: skip
    zenoh = f"tcp/127.0.0.1:{7447 + n}"
    viewer_port = 8080 + n if viewer_port is None else viewer_port
    mavsdk = f"udpin://0.0.0.0:{ports['api']}"
    altitude_m = policy_entry(
        policy
    ).altitude_m  # where the policy flies best (the DQN: the 25 m it was trained at)
    run_dir.mkdir(parents=True, exist_ok=True)
    video = run_dir / "demo.mp4"
    procs: list[_Proc] = []
    signed = ["--signing-key", str(signing_key)] if signing_key is not None else []
    try:
        sitl = _Proc(
            "sitl",
            [
                "sitl",
                "--scenario",
                scenario,
                "--run-dir",
                str(run_dir),
                "--params-file",
                str(run_dir / "params.json"),
                "--zenoh-listen",
                zenoh,
                *(arg for name, port in ports.items() for arg in (f"--{name}-port", str(port))),
                *signed,
            ],
            run_dir / "sitl.log",
        )
        procs.append(sitl)
        time.sleep(2.0)
        if not sitl.alive():
            raise RuntimeError("the SITL exited at start:\n" + "\n".join(sitl.lines[-10:]))
        agent = _Proc(
            "agent",
            [
                "agent",
                "--tracker",
                tracker,
                "--policy",
                policy,
                "--altitude",
                str(altitude_m),
                "--status-file",
                str(run_dir / "agent-status.json"),
                "--mavlink",
                f"udpin:127.0.0.1:{ports['onboard']}",
                "--zenoh-connect",
                zenoh,
                *signed,
            ],
            run_dir / "agent.log",
        )
        viewer = _Proc(
            "viewer",
            ["view", "--port", str(viewer_port), "--record", str(video), "--zenoh-connect", zenoh],
            run_dir / "viewer.log",
        )
        procs += [agent, viewer]
        _wait_ready(agent, viewer, run_dir / "agent-status.json", viewer_port)
        truth = TruthWatch(zenoh)
        try:
            lift = asyncio.run(
                takeoff_hover(mavsdk, altitude_m=altitude_m, hover_s=1.0, land=False, signing_key=signing_key)
            )
            selected: list[float] = []

            def select() -> tuple[float, float, float, float]:
                """The operator's rectangle, drawn when the script selects, on the view it has then."""
                selected.append(time.monotonic())
                return truth.wait_box(30)

            flown = asyncio.run(
                track(
                    mavsdk,
                    rect=select,
                    altitude_m=altitude_m,
                    seconds=seconds,
                    land=True,
                    signing_key=signing_key,
                )
            )
            start = selected[0]  # measured from the selection: the offboard take-over, then the following
            until = start + flown["offboard_s"] + flown["tracked_s"]
            seen = truth.metrics(start, until)
        finally:
            truth.close()
        if not agent.alive():
            raise RuntimeError("the agent died:\n" + "\n".join(agent.lines[-10:]))
    finally:
        for p in reversed(procs):
            p.stop()
    summary = next((json.loads(line) for line in reversed(agent.lines) if line.startswith("{")), {})
    figures = {
        "takeoff_s": lift["takeoff_s"],
        "followed_s": flown["tracked_s"],
        "in_view_fraction": seen["in_view_fraction"],
        "mean_center_error": seen["mean_center_error"],
        "time_to_first_loss_s": seen["time_to_first_loss_s"],
        "agent_tracking_fraction": flown["tracked_fraction"],
        "agent_latency_ms_p50": summary.get("latency_ms_p50"),
        "agent_latency_ms_p99": summary.get("latency_ms_p99"),
        "land_s": flown.get("land_s"),
        "video": str(video) if video.exists() and video.stat().st_size > 0 else None,
        "flight_log": str(max(run_dir.glob("*.tlog"), key=os.path.getmtime, default="")) or None,
    }
    (run_dir / "metrics.json").write_text(json.dumps(figures, indent=1))
    return figures
