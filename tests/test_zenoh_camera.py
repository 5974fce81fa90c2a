"""The camera over a real Zenoh session, across processes; gimbal control over MAVLink; the viewer in
Chromium."""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import cv2
import numpy as np
import pytest
from pymavlink import mavutil

from tests.conftest import REPO, free_tcp_port, wait_until

M = mavutil.mavlink


def test_subscriber_in_another_process_gets_frames_at_rate_with_headers(sitl_process):
    sitl = sitl_process(speed=1.0)
    r = sitl.probe(3.0)
    assert r["errors"] == [] and r["frames"] >= 0.85 * 30 * 3
    assert (r["width"], r["height"], r["encoding"]) == (640, 480, "BGR8")
    assert abs(r["fx"] - 320 / math.tan(math.radians(40))) < 0.01
    assert r["seq_increasing"] and r["sim_time_increasing"]
    assert (
        abs(r["rate_sim_hz"] - 30.0) < 0.5
    )  # in sim time: what the wall clock gives is the benchmarks' to say
    print(
        f"wall rate {r['rate_wall_hz']:.1f} Hz; latency p50 {r['latency_ms_p50']:.2f} ms, p99 "
        f"{r['latency_ms_p99']:.2f} ms"
    )


def _sim_rate(gcs, seconds: float) -> float:
    """Sim seconds per wall second, from ATTITUDE.time_boot_ms."""
    gcs.drain()
    first = gcs.recv("ATTITUDE", 5)
    t0 = time.monotonic()
    last = first
    while time.monotonic() - t0 < seconds:
        m = gcs.recv("ATTITUDE", 1)
        last = m or last
    return (last.time_boot_ms - first.time_boot_ms) / 1000 / (time.monotonic() - t0)


def test_stalled_and_vanished_subscribers_change_nothing(sitl_process, client_for):
    sitl = sitl_process(speed=1.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    baseline = _sim_rate(gcs, 3.0)
    rss0 = sitl.rss_mb()
    slow = sitl.probe(30.0, "--stall", "0.5", background=True)
    frozen = sitl.probe(30.0, background=True)
    time.sleep(3.0)
    os.kill(frozen.pid, signal.SIGSTOP)  # a subscriber that stops reading altogether
    try:
        loaded = _sim_rate(gcs, 6.0)
        fresh = sitl.probe(2.0)
    finally:
        os.kill(frozen.pid, signal.SIGKILL)
        slow.kill()
    grown = sitl.rss_mb() - rss0
    print(
        f"sim rate {baseline:.3f} alone, {loaded:.3f} with a stalled and a frozen subscriber; RSS "
        f"+{grown:.1f} MB"
    )
    assert loaded > 0.92 * baseline  # the subscribers cost the simulation nothing it had alone
    assert fresh["frames"] >= 0.8 * 30 * 2 and fresh["errors"] == []
    assert grown < 60
    # the frozen subscriber vanished: still fine
    assert _sim_rate(gcs, 2.0) > 0.9 * baseline


def test_gimbal_follows_mavlink_gimbal_commands(sitl_process, client_for):
    sitl = sitl_process(speed=1.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()

    def pitch_yaw():
        gcs.drain()
        m = gcs.recv("GIMBAL_DEVICE_ATTITUDE_STATUS", 3)
        w, x, y, z = m.q
        pitch = math.degrees(math.asin(max(-1, min(1, 2 * (w * y - z * x)))))
        yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        return pitch, yaw

    def reaches(pitch, yaw=None):
        def there():
            p, y = pitch_yaw()
            return abs(p - pitch) < 1.5 and (yaw is None or abs(y - yaw) < 1.5)

        return there

    assert abs(pitch_yaw()[0] - (-60)) < 1.0
    assert gcs.command(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -80, 30, 0, 0, 0, 0, 0) == 0
    wait_until(reaches(-80, 30), 5.0, "the gimbal at pitch -80, yaw 30 (it slews at 90 deg/s)")
    assert gcs.command(M.MAV_CMD_DO_MOUNT_CONTROL, -45, 0, 0, 0, 0, 0, 2) == 0
    wait_until(reaches(-45), 5.0, "the gimbal at pitch -45")
    gcs.mav.gimbal_manager_set_pitchyaw_send(
        1, 1, 0, 0, math.radians(-20), float("nan"), float("nan"), float("nan")
    )
    wait_until(reaches(-20), 5.0, "the gimbal at pitch -20")
    assert gcs.command(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, float("inf"), 0) == 2  # DENIED
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION) == 0


def test_bad_scenario_refused_at_start(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[targets]]\nid='c'\nkind='car'\nbehaviour='walk'\n")
    out = subprocess.run(
        [sys.executable, "-m", "skytrack", "sitl", "--scenario", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert out.returncode == 2
    assert str(bad) in out.stderr and "targets.0" in out.stderr and "do not 'walk'" in out.stderr


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(
    CHROMIUM is None and not os.environ.get("CI"),
    reason="Debian's chromium is not installed (.ci/run installs it)",
)
@pytest.mark.e2e
def test_viewer_in_headless_chromium(sitl_process, tmp_path):
    assert CHROMIUM, "chromium must be installed in CI"
    sitl = sitl_process(speed=1.0, args=["--scenario", "look-alikes"])
    port = free_tcp_port()
    video = tmp_path / "view.mp4"
    viewer = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skytrack",
            "view",
            "--port",
            str(port),
            "--host",
            "127.0.0.1",
            "--zenoh-connect",
            sitl.zenoh,
            "--no-multicast-scouting",
            "--record",
            str(video),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        url = f"http://127.0.0.1:{port}"

        def serving():
            try:
                return b'"frames_received": 0' not in urllib.request.urlopen(url + "/stats", timeout=2).read()
            except OSError:
                return False  # not listening yet

        wait_until(serving, 30, "the viewer to serve frames", every_s=0.3)
        shot = tmp_path / "shot.png"
        subprocess.run(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={tmp_path / 'chrome'}",
                "--window-size=720,620",
                "--virtual-time-budget=3000",
                f"--screenshot={shot}",
                url + "/",
            ],
            capture_output=True,
            timeout=90,
        )
        stats = eval(
            urllib.request.urlopen(url + "/stats", timeout=2)
            .read()
            .decode()
            .replace("true", "True")
            .replace("false", "False")
        )
        img = cv2.imread(str(shot))
        assert img is not None, "chromium wrote no screenshot"
        live = img[60:540, 10:650]  # where the <img> sits on the page
        assert stats["frames_served"] > 0, stats  # the browser's MJPEG connection got frames
        assert live.std() > 3 and not np.all(live == live[0, 0])
    finally:
        viewer.send_signal(signal.SIGTERM)
        viewer.wait(timeout=20)
    cap = cv2.VideoCapture(str(video))
    frames = 0
    while cap.read()[0]:
        frames += 1
    assert frames > 10


def test_viewer_draws_truth_and_the_agents_track(sitl_process, tmp_path):
    """A track published on the agent's key shows up on the viewer's frames (orange), truth in green."""
    import json as _json

    import zenoh

    from skytrack.ground import wire
    from skytrack.ground.zenoh_io import ZenohConfig
    from skytrack.viewer import Viewer, serve

    sitl = sitl_process(speed=1.0, args=["--scenario", "car-straight"])
    cfg = ZenohConfig(connect=[sitl.zenoh], multicast_scouting=False)
    viewer = Viewer(cfg)
    port = free_tcp_port()
    server = serve(viewer, "127.0.0.1", port)
    session = zenoh.open(cfg.to_zenoh())
    pub = session.declare_publisher(wire.track_key())
    try:
        wait_until(lambda: viewer.frames_received >= 5, 30, "five frames in the viewer")

        def box_drawn():
            # the agent's track message, stamped with the sim time of the frames the viewer gets
            track = {
                "seq": 0,
                "time_us": viewer.last_time_us,
                "box": [200, 150, 120, 90],
                "confidence": 0.9,
                "action": "tracking",
            }
            pub.put(_json.dumps(track))
            jpg = urllib.request.urlopen(f"http://127.0.0.1:{port}/frame.jpg", timeout=5).read()
            img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
            edge = img[150:152, 210:310].reshape(-1, 3).mean(axis=0)  # top edge of the track box
            return edge[2] > 200 and edge[1] > 150 and edge[0] < 80  # orange (BGR 0, 200, 255)

        wait_until(box_drawn, 10, "the agent's box in the served frame", every_s=0.1)
        truth = next(reversed(viewer._truths.values()))
        assert [t["id"] for t in truth["targets"]] == ["car-1"] and "visible_fraction" in truth["targets"][0]
    finally:
        pub.undeclare()
        session.close()
        server.shutdown()
        viewer.close()


def test_zenoh_endpoint_in_use_is_a_clear_error(sitl_process):
    sitl = sitl_process(speed=1.0)
    from tests.conftest import free_udp_port

    def listening():
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", sitl.zenoh_port)) == 0

    wait_until(listening, 30, "the SITL's Zenoh endpoint")
    ports = [str(free_udp_port()) for _ in range(4)]
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "skytrack",
            "sitl",
            "--zenoh-listen",
            sitl.zenoh,
            "--tcp-port",
            "0",
            "--gcs-port",
            ports[0],
            "--api-port",
            ports[1],
            "--gcs-local-port",
            ports[2],
            "--api-local-port",
            ports[3],
            "--duration",
            "1",
            "--run-dir",
            str(sitl.tmp / "second"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert out.returncode == 2 and "cannot open Zenoh" in out.stderr
