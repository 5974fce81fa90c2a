"""`skytrack agent` and `skytrack sitl` as processes: a ground station selects the target over MAVLink,
the agent takes OFFBOARD and keeps the car in view; when the pilot takes over, it stops commanding."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest
from pymavlink import mavutil

from tests.conftest import REPO, TruthWatch, wait_until

M = mavutil.mavlink
SCENARIO = str(REPO / "tests" / "data" / "car-ahead.toml")
HOLD = 4 << 16 | 3 << 24  # PX4 AUTO.LOITER


def _take_off(gcs, altitude_m: float, wait_hold: bool = True, timeout_s: float = 40.0) -> None:
    """The pilot's part: take-off altitude, arm, take off (and wait for the hover in Hold)."""
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", altitude_m, M.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE", 3, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT") is not None
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF) == 0
    if wait_hold:
        gcs.wait_for(
            lambda m: m.get_srcComponent() == 1 and m.custom_mode == HOLD,
            timeout_s,
            "hold after take-off",
            "HEARTBEAT",
        )


def test_ground_station_selects_target_agent_keeps_it_in_view_and_yields_to_the_pilot(
    sitl_process, client_for
):
    # at half speed: what is asserted is how the agent flies, not whether this host (shared with other test
    # runs) has the CPU to run CSRT, the renderer and the physics in real time at once; under load at real
    # time the agent acted on ever older frames and lost the car (69 % in view in one loaded run)
    sitl = sitl_process(speed=0.5, args=["--scenario", SCENARIO])
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    agent = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skytrack",
            "agent",
            "--mavlink",
            f"udpin:127.0.0.1:{sitl.onboard_port}",
            "--zenoh-connect",
            sitl.zenoh,
            "--tracker",
            "csrt",
            "--altitude",
            "20",
            "--duration",
            "120",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output: list[str] = []
    threading.Thread(target=lambda: output.extend(iter(agent.stdout.readline, "")), daemon=True).start()
    truth = TruthWatch(sitl.zenoh)
    try:
        _take_off(gcs, 20.0, timeout_s=80.0)
        wait_until(
            lambda: truth.latest is not None and truth.latest["box"], 10, "the car in the truth stream"
        )
        x, y, w, h = truth.latest["box"]
        W, H = 640, 480
        # the operator draws a rectangle around the car and asks the camera to track it
        assert (
            gcs.command(
                M.MAV_CMD_CAMERA_TRACK_RECTANGLE,
                x / W,
                y / H,
                (x + w) / W,
                (y + h) / H,
                target_component=M.MAV_COMP_ID_CAMERA,
            )
            == 0
        )
        gcs.wait_for(
            lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 16) & 0xFF == 6,
            20,
            "OFFBOARD",
            "HEARTBEAT",
        )
        status = gcs.recv(
            "CAMERA_TRACKING_IMAGE_STATUS",
            6,
            cond=lambda m: m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
        )
        assert status is not None and 0 <= status.point_x <= 1
        start = time.monotonic()
        time.sleep(20)  # 10 s of flight on the vehicle's clock
        in_view, frames = truth.in_view_since(start)
        print(f"car in view {in_view:.0%} of {frames} frames while the agent flew")
        assert in_view > 0.8

        # the pilot takes over: Hold. The agent must not take OFFBOARD back.
        assert gcs.set_mode(4, 3) == 0
        time.sleep(6)  # 3 s on the vehicle's clock: the agent had every chance to take OFFBOARD back
        gcs.drain()
        hb = gcs.recv("HEARTBEAT", 3, cond=lambda m: m.get_srcComponent() == 1)
        assert hb.custom_mode == (4 << 16 | 3 << 24), "the agent took control back from the pilot"
        # and a bad rectangle is refused
        assert (
            gcs.command(
                M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.9, 0.9, 0.1, 0.1, target_component=M.MAV_COMP_ID_CAMERA
            )
            == M.MAV_RESULT_DENIED
        )
    finally:
        truth.close()
        agent.terminate()
        agent.wait(timeout=20)
    summary = json.loads(next(line for line in reversed(output) if line.startswith("{")))
    print(
        "agent latency frame->setpoint p50 %.1f ms p99 %.1f ms"
        % (summary["latency_ms_p50"], summary["latency_ms_p99"])
    )
    assert summary["setpoints"] > 100


def _status(path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # not written yet (the agent is still starting)
        return None


def _wait_status(path, predicate, timeout: float, what: str) -> dict:
    def status():
        s = _status(path)
        return s if s is not None and predicate(s) else None

    return wait_until(status, timeout, f"the agent's status: {what}", every_s=0.2)


def test_agent_outlives_a_killed_sitl_reconnects_to_its_restart_and_tracks_again(
    sitl_process, client_for, tmp_path
):
    sitl = sitl_process(speed=1.0, args=["--scenario", "car-follow"])  # the car waits for the take-off
    status = tmp_path / "agent-status.json"
    agent = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skytrack",
            "agent",
            "--mavlink",
            f"udpin:127.0.0.1:{sitl.onboard_port}",
            "--zenoh-connect",
            sitl.zenoh,
            "--tracker",
            "csrt",
            "--altitude",
            "20",
            "--status-file",
            str(status),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    truth = None
    try:
        _wait_status(
            status, lambda s: s["autopilot_link"] and (s["last_frame_age_s"] or 9) < 1, 30, "saw the SITL"
        )
        sitl.proc.kill()  # the SITL crashes: no frames, no heartbeats
        sitl.proc.wait()
        gone = _wait_status(
            status, lambda s: not s["autopilot_link"] and s["last_frame_age_s"] > 1.5, 10, "noticed the loss"
        )
        assert agent.poll() is None and not gone["engaged"]
        sitl.start()  # the same ports again
        back = _wait_status(
            status,
            lambda s: s["autopilot_link"] and s["last_frame_age_s"] < 1 and s["frames"] > gone["frames"],
            40,
            "reconnected to the restarted SITL",
        )
        assert agent.poll() is None, "the agent died with its peer"

        gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
        gcs.wait_ready()
        truth = TruthWatch(sitl.zenoh)
        _take_off(gcs, 20.0)
        x0, y0, x1, y1 = truth.wait_box(10)
        assert (
            gcs.command(
                M.MAV_CMD_CAMERA_TRACK_RECTANGLE, x0, y0, x1, y1, target_component=M.MAV_COMP_ID_CAMERA
            )
            == 0
        )
        gcs.wait_for(
            lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 16) & 0xFF == 6,
            10,
            "OFFBOARD",
            "HEARTBEAT",
        )
        start = time.monotonic()
        time.sleep(8)
        in_view, frames = truth.in_view_since(start)
        print(
            f"after the SITL's restart (frames {gone['frames']} -> {back['frames']}): car in view "
            f"{in_view:.0%} of {frames} frames"
        )
        assert in_view > 0.8
    finally:
        if truth is not None:
            truth.close()
        agent.terminate()
        agent.wait(timeout=20)


def test_agent_acquires_the_car_by_itself_once_hovering(sitl_process, client_for, tmp_path):
    """--auto-acquire car: the detector's car nearest the image centre, taken once the pilot has it
    hovering."""
    sitl = sitl_process(speed=1.0, args=["--scenario", "car-follow"])
    agent = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skytrack",
            "agent",
            "--mavlink",
            f"udpin:127.0.0.1:{sitl.onboard_port}",
            "--zenoh-connect",
            sitl.zenoh,
            "--altitude",
            "20",
            "--auto-acquire",
            "car",
            "--duration",
            "90",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output: list[str] = []
    threading.Thread(target=lambda: output.extend(iter(agent.stdout.readline, "")), daemon=True).start()
    truth = TruthWatch(sitl.zenoh)
    try:
        gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
        gcs.wait_ready()
        _take_off(gcs, 20.0, wait_hold=False)
        assert gcs.mode(3) != (6, 0), "the agent must not take control while taking off"
        gcs.wait_for(
            lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 16) & 0xFF == 6,
            40,
            "the agent taking OFFBOARD by itself",
            "HEARTBEAT",
        )
        status = gcs.recv(
            "CAMERA_TRACKING_IMAGE_STATUS",
            3,
            cond=lambda m: m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
        )
        assert status is not None
        x, y = status.point_x * 640, status.point_y * 480
        bx, by, bw, bh = truth.latest["box"]
        assert bx - 10 <= x <= bx + bw + 10 and by - 10 <= y <= by + bh + 10, (
            "it acquired something else than the car"
        )
        start = time.monotonic()
        time.sleep(10)
        in_view, frames = truth.in_view_since(start)
        print(f"auto-acquired: car in view {in_view:.0%} of {frames} frames")
        assert in_view > 0.8
    finally:
        truth.close()
        agent.terminate()
        agent.wait(timeout=20)
    assert any("auto-acquired a car" in line for line in output), output[-5:]


def test_a_heartbeat_from_before_the_switch_to_offboard_does_not_make_the_agent_yield():
    """The agent asks for OFFBOARD after its first setpoints; a heartbeat the autopilot sent just before it
    switched can still arrive. Taken for the pilot leaving OFFBOARD, it once stopped the setpoints, and the
    offboard-loss failsafe put the demo's vehicle in Hold a second into the flight."""
    from skytrack.agent.flight import VelocityCommand
    from skytrack.agent.live import PX4_OFFBOARD, AgentConfig, LiveAgent
    from skytrack.ground.zenoh_io import ZenohConfig
    from tests.conftest import free_udp_port

    port = free_udp_port()
    agent = LiveAgent(AgentConfig(mavlink=f"udpin:127.0.0.1:{port}", zenoh=ZenohConfig(), detector="none"))
    autopilot = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    flags = M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def heartbeat(custom_mode: int):
        autopilot.mav.heartbeat_send(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, flags, custom_mode, M.MAV_STATE_ACTIVE
        )
        wanted = ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

        def seen():
            agent._poll_mavlink()
            return agent.mode == wanted

        wait_until(seen, 2, f"the agent to read mode {wanted} from the heartbeat", every_s=0.01)

    try:
        heartbeat(HOLD)
        agent._start((0.4, 0.4, 0.6, 0.6))
        for _ in range(agent.config.setpoints_before_offboard):
            agent._send_setpoint(VelocityCommand())
        request = autopilot.recv_match(type="COMMAND_LONG", blocking=True, timeout=2)
        assert (
            request is not None
            and request.command == M.MAV_CMD_DO_SET_MODE
            and request.param2 == PX4_OFFBOARD
        )
        heartbeat(HOLD)  # sent before the switch
        assert agent.engaged
        heartbeat(PX4_OFFBOARD << 16)
        heartbeat(HOLD)  # now the pilot (or a failsafe) took over: the agent stops commanding
        assert not agent.engaged
    finally:
        agent.close()
        autopilot.close()


def test_the_agent_stops_commanding_when_the_autopilot_never_enters_offboard(monkeypatch):
    """An autopilot that ignores the request (a refusal, a lost command): no heartbeat shows OFFBOARD, so
    after
    OFFBOARD_CONFIRM_S the agent stops streaming instead of waiting forever; it never asks again on its
    own."""
    import skytrack.agent.live
    from skytrack.agent.flight import VelocityCommand
    from skytrack.agent.live import AgentConfig, LiveAgent
    from skytrack.ground.zenoh_io import ZenohConfig
    from tests.conftest import free_udp_port

    monkeypatch.setattr(skytrack.agent.live, "OFFBOARD_CONFIRM_S", 0.2)
    port = free_udp_port()
    live = LiveAgent(AgentConfig(mavlink=f"udpin:127.0.0.1:{port}", zenoh=ZenohConfig(), detector="none"))
    autopilot = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    flags = M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    try:
        autopilot.mav.heartbeat_send(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, flags, HOLD, M.MAV_STATE_ACTIVE
        )

        def in_hold():
            live._poll_mavlink()
            return live.mode[0] == 4

        wait_until(in_hold, 2, "the agent to read Hold from the heartbeat", every_s=0.01)
        live._start((0.4, 0.4, 0.6, 0.6))
        for _ in range(live.config.setpoints_before_offboard):
            live._send_setpoint(VelocityCommand())

        def gave_up():
            autopilot.mav.heartbeat_send(
                M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, flags, HOLD, M.MAV_STATE_ACTIVE
            )
            live._poll_mavlink()
            return not live.engaged

        wait_until(gave_up, 3, "the agent to stop streaming (no OFFBOARD in the heartbeats)")
        requests = []
        while (msg := autopilot.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.3)) is not None:
            requests.append(msg.command)
        assert requests == [M.MAV_CMD_DO_SET_MODE]
    finally:
        live.close()
        autopilot.close()


@pytest.mark.parametrize("detector,camera", [("sim", "simulator"), ("none", "simulator"), ("sim", "real")])
def test_a_checked_tracker_is_checked_by_the_agents_own_detector_or_not_at_all(detector, camera):
    """The default tracking unit (`dqn-ground`, a checked `dqn`): the check runs the agent's detector (a
    second instance at the check's low threshold; the agent's own keeps its threshold for acquisition), and
    it sees the camera's view from the frame's header. With `--detector none` nothing checks, nor does the
    simulator's detector check a real camera's frames (their pose is NaN, so there is no view either)."""
    from types import SimpleNamespace

    from skytrack.agent import detector_check
    from skytrack.agent.live import AgentConfig, LiveAgent
    from skytrack.agent.policies import FLIGHT_DEFAULT_TRACKER
    from skytrack.ground.zenoh_io import ZenohConfig
    from tests.conftest import free_udp_port
    from tests.test_siamdqn import _scene

    frames, boxes = _scene(n=2)
    config = AgentConfig(
        mavlink=f"udpin:127.0.0.1:{free_udp_port()}",
        zenoh=ZenohConfig(),
        detector=detector,
        tracker=FLIGHT_DEFAULT_TRACKER,
    )
    nan = float("nan")
    header = SimpleNamespace(
        width=320,
        height=240,
        position=(0.0, 0.0, -25.0) if camera == "simulator" else (nan,) * 3,
        attitude=(0.7071, 0.0, 0.0, 0.7071) if camera == "simulator" else (nan,) * 4,  # (straight down)
        fx=277.0,
        fy=277.0,
        cx=160.0,
        cy=120.0,
    )
    agent = LiveAgent(config)
    try:
        agent._start((0.2, 0.4, 0.3, 0.5))
        agent._on_new_frame(header, frames[0], command=False)
        checked = agent.tracker
        assert isinstance(checked, detector_check.DetectorChecked) and agent.state == "tracking"
        assert (checked.view is not None) == (camera == "simulator")
        if camera == "simulator":  # (25 m up, looking straight down: the frame's centre is under the camera)
            assert checked.view.to_ground((160.0, 120.0)) == pytest.approx([0.0, 0.0], abs=1e-3)
        if detector == "none" or camera == "real":
            assert checked.detector is None and not checked.checking
        else:
            assert checked.detector is not agent.detector and checked.detector is agent._check_detector()
            assert checked.detector.threshold == detector_check.DETECT_THRESHOLD
            assert agent.detector.threshold == 0.35
    finally:
        agent.close()
