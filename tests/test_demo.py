"""The README's main command, shortened: `skytrack demo` runs the stack natively and follows the car."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2

from tests.conftest import REPO, free_tcp_port


def _free_instance() -> int:
    """A PX4-style instance number whose ports (every MAVLink port + N, Zenoh 7447 + N) are all free here."""
    import random
    import socket

    # from the OS's entropy, not the global generator: earlier tests seed that one, and two runs at once then
    # drew the same instance (865 in both) and collided on its Zenoh port
    rng = random.SystemRandom()
    for _ in range(200):
        n = rng.randint(1, 1000)
        try:
            for port, kind in [
                (p + n, socket.SOCK_DGRAM) for p in (14550, 18570, 14540, 14580, 14030, 14280)
            ] + [
                (5760 + n, socket.SOCK_STREAM),
                (7447 + n, socket.SOCK_STREAM),
            ]:
                with socket.socket(socket.AF_INET, kind) as s:
                    s.bind(("127.0.0.1", port))
            return n
        except OSError:
            continue
    raise RuntimeError("no free instance")


def test_demo_follows_the_car_and_writes_metrics_video_and_log(tmp_path):
    run_dir = tmp_path / "demo"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "skytrack",
            "demo",
            "--seconds",
            "12",
            "--run-dir",
            str(run_dir),
            "--viewer-port",
            str(free_tcp_port()),
            "--instance",
            str(_free_instance()),  # ports of its own: two test runs can share the machine
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    assert "in_view_fraction" in r.stdout
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["in_view_fraction"] > 0.9 and m["followed_s"] > 11
    assert m["mean_center_error"] < 0.3
    assert m["agent_latency_ms_p99"] is not None
    video = cv2.VideoCapture(m["video"])
    assert video.isOpened() and video.get(cv2.CAP_PROP_FRAME_COUNT) > 300
    assert m["flight_log"].endswith(".tlog")
