"""Several vehicles in containers: docker/compose.fleet.yaml's three SITL instances and three agents, each
agent picking and following its own car, all flown by one MAVSDK script from the host (scripts/fleet.py).

Slow tier (`bash tests/run.sh -m slow`): six containers on a 2-core machine take minutes. The images are
the ones test_compose builds, from the same wheelhouse and local base image (tests/docker_engine.sh)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import threading

import pytest
from pymavlink import mavutil

from skytrack.scripts.fleet import run_tracking
from tests.conftest import REPO, free_udp_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]

PROJECT = f"skytrack-fleet-test-{os.getpid()}"
COMPOSE = ["docker", "compose", "-p", PROJECT, "-f", str(REPO / "docker" / "compose.fleet.yaml")]
API = [free_udp_port() for _ in range(3)]
GCS = free_udp_port()


def _compose(env, *args, timeout=1200):
    r = subprocess.run([*COMPOSE, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"docker compose {' '.join(args)}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"


def test_three_vehicles_three_agents_each_track_their_own_car(tmp_path):
    base = os.environ.get("SKYTRACK_TEST_BASE_IMAGE")
    if not base:
        pytest.fail(
            "no local base image: run the tests with `bash tests/run.sh -m slow` (tests/docker_engine.sh)"
        )
    env = {
        **os.environ,
        "BASE_IMAGE": base,
        "SKYTRACK_TAG": PROJECT,
        "SKYTRACK_MAVLINK__GCS_PORT": str(GCS),
        **{f"SKYTRACK_FLEET_API_PORT_{n}": str(port) for n, port in enumerate(API)},
    }
    systems: set[int] = set()
    gcs = mavutil.mavlink_connection(f"udpin:0.0.0.0:{GCS}", source_system=254, dialect="common")
    stop = threading.Event()

    def listen() -> None:  # one ground station hears every vehicle, as QGroundControl on 14550
        while not stop.is_set():
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcComponent() == 1:
                systems.add(m.get_srcSystem())

    thread = threading.Thread(target=listen, daemon=True)
    try:
        _compose(env, "build")
        _compose(env, "up", "-d", "--wait", "--wait-timeout", "600")
        thread.start()
        addresses = [f"udpin://0.0.0.0:{port}" for port in API]
        figures = asyncio.run(run_tracking(addresses, altitude_m=20.0, seconds=30.0))
        print(figures)
        assert systems == {1, 2, 3}
        for f in figures:
            assert f["tracked_fraction"] > 0.8, figures
            assert f["land_s"] > 0, figures
    finally:
        stop.set()
        logs = subprocess.run(
            [*COMPOSE, "logs", "--no-color"], cwd=REPO, env=env, capture_output=True, text=True
        )
        (tmp_path / "fleet.log").write_text(logs.stdout + logs.stderr)
        subprocess.run(
            [*COMPOSE, "down", "-v", "--rmi", "all", "--timeout", "20"],
            cwd=REPO,
            env=env,
            capture_output=True,
        )
        gcs.close()
