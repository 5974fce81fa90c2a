"""The container stage: `docker compose up` on a real engine, driven from the host.

The images are built from the project's wheelhouse on a locally made Debian base
image (tests/docker_engine.sh, called by tests/run.sh, sets up the engine, Compose,
the base image and the wheels). From outside the containers, over the published
ports only: the MAVSDK scripts take off and ask the agent to track the car
(the operator's rectangle is read from the simulator's truth on Zenoh, as a
person would draw it on the video); the car must stay in view. Then the agent
container is killed mid-flight: the vehicle must go to Hold. The agent is
restarted and tracks again on command, until its network is cut (`docker
network disconnect`): Hold again. Reconnected, it tracks again on command; the
vehicle lands. Both failsafes are timed on the vehicle's clock from the flight
log: within COM_OF_LOSS_T + 0.2 s of the agent's last setpoint. `docker compose
down` leaves nothing running.
"""

from __future__ import annotations

import asyncio
import os
import subprocess
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from skytrack.scripts.takeoff_hover import run as takeoff_hover
from skytrack.scripts.track import run as track
from tests.conftest import REPO, TruthWatch, free_tcp_port, free_udp_port, wait_until

# Building the images and flying the stack takes minutes, more on a loaded machine: the per-test safety net
# (pyproject's 300 s) is raised here; nothing is asserted on time.
pytestmark = pytest.mark.timeout(1500)

# A project, image tag and host ports of this run's own, so that two test runs can share a machine.
PROJECT = f"skytrack-test-{os.getpid()}"
COMPOSE = ["docker", "compose", "-p", PROJECT, "-f", str(REPO / "docker" / "compose.yaml")]
PORTS = {
    # PX4's 14580: a client connecting in through the published port
    "SKYTRACK_HOST_API_PORT": free_udp_port(),
    "SKYTRACK_HOST_GCS_PORT": free_udp_port(),
    "SKYTRACK_HOST_TCP_PORT": free_tcp_port(),
    "SKYTRACK_HOST_ZENOH_PORT": free_tcp_port(),
    "SKYTRACK_VIEWER_PORT": free_tcp_port(),
    "SKYTRACK_MAVLINK__GCS_PORT": free_udp_port(),  # PX4's 14550 on the host, where the SITL sends
    "SKYTRACK_MAVLINK__API_PORT": free_udp_port(),
}
ADDRESS = f"udpout://127.0.0.1:{PORTS['SKYTRACK_HOST_API_PORT']}"
HOLD = (4, 3)  # PX4 AUTO.LOITER
OFFBOARD = (6, 0)


def _docker(*args: str) -> None:
    r = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"docker {' '.join(args)} failed: {r.stderr[-2000:]}"


def compose_ok(env: dict[str, str], *args: str) -> bool:
    return (
        subprocess.run([*COMPOSE, *args], cwd=REPO, env=env, capture_output=True, timeout=60).returncode == 0
    )


def offboard_loss_delays(tlog: Path) -> list[float]:
    """Sim seconds from the agent's last offboard setpoint to each "offboard signal lost" failsafe, read from
    a flight log (the vehicle's ATTITUDE stamps give its clock, at 20 Hz)."""
    reader = mavutil.mavlink_connection(str(tlog), dialect="common")
    now = last_setpoint = None
    delays = []
    while (msg := reader.recv_match()) is not None:
        t = msg.get_type()
        if t == "ATTITUDE" and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
            now = msg.time_boot_ms / 1000.0
        elif t == "SET_POSITION_TARGET_LOCAL_NED" and msg.get_srcComponent() == 100:
            last_setpoint = now
        elif t == "STATUSTEXT" and "offboard signal lost" in msg.text and None not in (now, last_setpoint):
            delays.append(now - last_setpoint)
    return delays


def compose(env: dict[str, str], *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    r = subprocess.run([*COMPOSE, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, (
        f"docker compose {' '.join(args)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    )
    return r


class ModeWatch:
    """A ground station on the host's ground-station port (the SITL sends there through host-gateway): the
    vehicle's mode over time."""

    def __init__(self) -> None:
        port = PORTS["SKYTRACK_MAVLINK__GCS_PORT"]
        self.conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{port}", source_system=254, dialect="common")
        self.log: list[tuple[float, tuple[int, int]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if (
                msg is not None
                and msg.get_srcComponent() == 1
                and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID
            ):
                self.log.append(
                    (time.monotonic(), ((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF))
                )

    def first(self, mode: tuple[int, int], after: float) -> float | None:
        return next((t for t, m in self.log if t >= after and m == mode), None)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    base = os.environ.get("SKYTRACK_TEST_BASE_IMAGE")
    if not base:
        pytest.fail(
            "no local base image: run the tests with `bash tests/run.sh`, which sets up the Docker engine, "
            "Compose and the base image (tests/docker_engine.sh)"
        )
    env = {**os.environ, "BASE_IMAGE": base, "SKYTRACK_TAG": PROJECT, **{k: str(v) for k, v in PORTS.items()}}
    t0 = time.monotonic()
    compose(env, "build")
    built = time.monotonic()
    compose(env, "up", "-d", "--wait", "--wait-timeout", "300")
    figures = {"build_s": built - t0, "time_to_healthy_s": time.monotonic() - built}
    print(
        f"\nimages built in {figures['build_s']:.0f} s; stack healthy {figures['time_to_healthy_s']:.1f} s "
        "after `up`"
    )
    try:
        yield env, figures
    finally:
        logs = subprocess.run(
            [*COMPOSE, "logs", "--no-color"], cwd=REPO, env=env, capture_output=True, text=True
        )
        (tmp_path_factory.getbasetemp() / "compose.log").write_text(logs.stdout + logs.stderr)
        subprocess.run(
            # this run's images go too (their layers stay in the builder's cache)
            [*COMPOSE, "down", "-v", "--rmi", "all", "--timeout", "20"],
            cwd=REPO,
            env=env,
            capture_output=True,
            timeout=300,
        )
        # ... and the cache is held to a bound: each run's build adds about 6 GB of layers, which filled
        # this machine's disk after about ten runs (the least recently used go first)
        subprocess.run(
            ["docker", "builder", "prune", "-f", "--keep-storage", "10GB"], capture_output=True, timeout=300
        )


def test_compose_stack_tracks_from_the_host_survives_an_agent_crash_and_a_network_cut_and_comes_down_clean(
    stack, tmp_path
):
    env, figures = stack
    truth = TruthWatch(
        f"tcp/127.0.0.1:{PORTS['SKYTRACK_HOST_ZENOH_PORT']}"
    )  # the SITL's published Zenoh port
    modes = ModeWatch()
    try:
        lift = asyncio.run(takeoff_hover(ADDRESS, altitude_m=20.0, hover_s=2.0, land=False))
        assert lift["altitude_m"] > 19.0

        # 1. the operator selects the car; the agent keeps it in view ...
        # 2. ... until its container dies mid-flight: the autopilot's offboard-loss failsafe holds the vehicle
        async def track_then_kill() -> tuple[dict, float, float]:
            task = asyncio.create_task(
                track(ADDRESS, rect=lambda: truth.wait_box(40), seconds=120.0, land=False)
            )
            while not modes.log or modes.log[-1][1] != OFFBOARD:
                await asyncio.sleep(0.1)
            start = time.monotonic()
            await asyncio.sleep(25.0)
            killed = time.monotonic()
            await asyncio.get_running_loop().run_in_executor(
                None, lambda: compose(env, "kill", "-s", "KILL", "agent")
            )
            return (
                await asyncio.wait_for(task, 60),
                start,
                killed,
            )  # the script sees the mode change and stops

        flown, start, killed = asyncio.run(track_then_kill())
        in_view, frames = truth.in_view_since(start, until=killed)
        figures["in_view_fraction"] = in_view
        print(
            f"car in view {in_view:.1%} of {frames} frames; the agent reported tracking "
            f"{flown['tracked_fraction']:.0%}"
        )
        assert frames > 300 and in_view > 0.9
        assert flown["tracked_fraction"] > 0.9 and flown["tracked_s"] < 60
        # the ground station's thread logs the heartbeat showing Hold, under load a little after
        # the MAVSDK script saw it
        held = wait_until(lambda: modes.first(HOLD, killed), 10, f"Hold after the kill ({modes.log[-5:]})")
        figures["hold_after_kill_s"] = held - killed
        print(f"agent killed: Hold {held - killed:.2f} s later (COM_OF_LOSS_T 1.0 s; heartbeats at 1 Hz)")
        # the figure is printed; what is asserted is the behaviour (Hold, not OFFBOARD without setpoints). The
        # delay seen here is the failsafe's 1 s, up to 1 s to the next 1 Hz heartbeat and this host's load.
        assert held - killed < 10.0

        # 3. restarted, it waits for a command, then tracks again ...
        t0 = time.monotonic()
        compose(env, "up", "-d", "--wait", "--no-deps", "agent")
        figures["agent_restart_s"] = time.monotonic() - t0
        print(f"agent restarted and healthy in {figures['agent_restart_s']:.1f} s")
        assert modes.log[-1][1] == HOLD, "a restarted agent must not take control before it is asked"
        agent_id = compose(env, "ps", "-q", "agent").stdout.strip()
        network = f"{PROJECT}_default"

        # 4. ... until its network goes (docker network disconnect): the failsafe holds the vehicle again
        async def track_then_cut() -> tuple[dict, float]:
            task = asyncio.create_task(
                track(ADDRESS, rect=lambda: truth.wait_box(20), seconds=120.0, land=False)
            )
            while modes.log[-1][1] != OFFBOARD:
                await asyncio.sleep(0.1)
            await asyncio.sleep(10.0)
            cut = time.monotonic()
            await asyncio.get_running_loop().run_in_executor(
                None, lambda: _docker("network", "disconnect", network, agent_id)
            )
            return await asyncio.wait_for(task, 60), cut

        flown, cut = asyncio.run(track_then_cut())
        assert flown["tracked_fraction"] > 0.8
        wait_until(lambda: modes.first(HOLD, cut), 10, f"Hold after the network cut ({modes.log[-5:]})")

        # 5. the network comes back: the agent finds its peers again and tracks when asked; then land
        _docker("network", "connect", network, agent_id)
        healthy = lambda: compose_ok(env, "exec", "-T", "agent", "skytrack", "health", "agent")  # noqa: E731
        wait_until(healthy, 90, "the agent receiving frames again after the network came back")
        assert modes.log[-1][1] == HOLD, "a reconnected agent must not take control before it is asked"
        start = time.monotonic()
        again = asyncio.run(track(ADDRESS, rect=lambda: truth.wait_box(20), seconds=15.0, land=True))
        in_view, frames = truth.in_view_since(
            start, until=start + again["offboard_s"] + again["tracked_s"]
        )  # not the landing
        print(
            f"after the network came back: car in view {in_view:.1%} of {frames} frames; landed in "
            f"{again['land_s']:.1f} s"
        )
        assert in_view > 0.8 and again["tracked_fraction"] > 0.8

        # the failsafe's delays, on the vehicle's clock from its flight log: the agent's last setpoint to the
        # switch to Hold, after the kill and after the network cut
        runs = tmp_path / "runs"
        compose(env, "cp", "sitl:/runs", str(runs))
        delays = [d for log in sorted(runs.glob("*.tlog")) for d in offboard_loss_delays(log)]
        print(f"offboard loss to Hold on the vehicle's clock: {', '.join(f'{d:.2f} s' for d in delays)}")
        assert len(delays) >= 2 and all(d <= 1.0 + 0.2 for d in delays), delays  # COM_OF_LOSS_T + 0.2 s
        figures["offboard_loss_to_hold_sim_s"] = max(delays)

        # the run folder on the volume has the flight log
        ls = compose(env, "exec", "-T", "sitl", "sh", "-c", "ls /runs")
        assert ".tlog" in ls.stdout and "agent-status.json" in ls.stdout, ls.stdout
    finally:
        truth.close()
        modes.close()
    compose(env, "down", "-v", "--timeout", "20")
    left = subprocess.run(
        ["docker", "ps", "-a", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"],
        capture_output=True,
        text=True,
    )
    nets = subprocess.run(
        ["docker", "network", "ls", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"],
        capture_output=True,
        text=True,
    )
    assert left.stdout.strip() == "" and nets.stdout.strip() == ""
    print("figures: " + ", ".join(f"{k}={v:.2f}" for k, v in figures.items()))


@pytest.mark.slow
def test_compose_train_profile_trains_over_a_ray_head_and_worker_and_serves_tensorboard():
    """`docker compose --profile train up`: a Ray head and a worker in containers, the learner on both, and
    TensorBoard serving what it wrote (slow: builds the training image)."""
    import json
    import urllib.request

    base = os.environ.get("SKYTRACK_TEST_BASE_IMAGE")
    if not base:
        pytest.fail("no local base image: run the tests with `bash tests/run.sh` (tests/docker_engine.sh)")
    project = f"{PROJECT}-train"
    tensorboard = free_tcp_port()
    env = {
        **os.environ,
        "BASE_IMAGE": base,
        "SKYTRACK_TAG": project,
        "SKYTRACK_TENSORBOARD_PORT": str(tensorboard),
        "SKYTRACK_TRAIN_ARGS": "--total-timesteps 600 --episode-s 2 --scenario car-straight "
        "--learning-starts 100 --buffer-size 2000 --seq-len 8 --batch-size 4",
    }
    cmd = [
        "docker",
        "compose",
        "-p",
        project,
        "-f",
        str(REPO / "docker" / "compose.yaml"),
        "--profile",
        "train",
    ]
    try:
        build = subprocess.run([*cmd, "build"], env=env, capture_output=True, text=True, timeout=900)
        assert build.returncode == 0, build.stderr[-3000:]
        up = subprocess.run(
            [*cmd, "up", "--no-build", "--abort-on-container-exit", "--exit-code-from", "trainer", "trainer",
             "ray-head", "ray-worker"],
            env=env, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert up.returncode == 0, up.stdout[-3000:]
        assert "2 actors on 2 Ray node(s)" in up.stdout and "trained 600 steps" in up.stdout, up.stdout[
            -3000:
        ]
        tb = subprocess.run(
            [*cmd, "up", "-d", "--no-build", "tensorboard"], env=env, capture_output=True, timeout=120
        )
        assert tb.returncode == 0, tb.stderr

        def scalars():
            try:
                url = f"http://127.0.0.1:{tensorboard}/data/plugin/scalars/tags"
                return json.loads(urllib.request.urlopen(url, timeout=3).read()).get(".", {})
            except OSError:
                return None

        tags = wait_until(scalars, 60, "TensorBoard serving the run's scalars", every_s=1.0)
        assert {"charts/episodic_return", "losses/td_loss", "charts/epsilon"} <= set(tags)
    finally:
        subprocess.run([*cmd, "down", "-v", "--rmi", "all", "--timeout", "20"], env=env, capture_output=True,
                       timeout=300)  # fmt: skip


@pytest.mark.slow
def test_compose_signing_override_signs_every_link_and_refuses_the_unsigned(tmp_path):
    """`docker/compose.signing.yaml`: the SITL and the agent get one key as a secret; the healthchecks pass
    (they sign), the MAVSDK script flies through its signing relay, the agent tracks (its setpoints are
    signed), and an unsigned command from the host is refused (slow: a second stack)."""
    from skytrack.ground.signing import new_key, write_key

    base = os.environ.get("SKYTRACK_TEST_BASE_IMAGE")
    if not base:
        pytest.fail("no local base image: run the tests with `bash tests/run.sh` (tests/docker_engine.sh)")
    key = tmp_path / "mavlink.key"
    write_key(key, new_key())
    project = f"{PROJECT}-signed"
    udp = (
        "SKYTRACK_HOST_API_PORT",
        "SKYTRACK_HOST_GCS_PORT",
        "SKYTRACK_MAVLINK__GCS_PORT",
        "SKYTRACK_MAVLINK__API_PORT",
    )
    ports = {k: str(free_udp_port() if k in udp else free_tcp_port()) for k in PORTS}
    env = {**os.environ, "BASE_IMAGE": base, "SKYTRACK_TAG": project, "SKYTRACK_SIGNING_KEY_FILE": str(key)}
    env.update(ports)
    cmd = ["docker", "compose", "-p", project, "-f", str(REPO / "docker" / "compose.yaml"),
           "-f", str(REPO / "docker" / "compose.signing.yaml")]  # fmt: skip

    def run(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
        r = subprocess.run([*cmd, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
        assert r.returncode == 0, f"{' '.join(args)}: {r.stdout[-2000:]}{r.stderr[-2000:]}"
        return r

    address = f"udpout://127.0.0.1:{ports['SKYTRACK_HOST_API_PORT']}"
    truth = None
    try:
        run("build")
        run("up", "-d", "--wait", "--wait-timeout", "300")  # healthy: the SITL's healthcheck signs
        truth = TruthWatch(f"tcp/127.0.0.1:{ports['SKYTRACK_HOST_ZENOH_PORT']}")
        lift = asyncio.run(takeoff_hover(address, altitude_m=20.0, hover_s=1.0, land=False, signing_key=key))
        assert lift["altitude_m"] > 19.0
        flown = asyncio.run(
            track(address, rect=lambda: truth.wait_box(40), seconds=15.0, land=True, signing_key=key)
        )
        assert flown["tracked_fraction"] > 0.8  # the agent's signed setpoints flew it
        # an unsigned ground station on the published TCP port: its arm command gets no answer
        gcs = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{ports['SKYTRACK_HOST_TCP_PORT']}", source_system=250
        )
        try:
            hb = gcs.wait_heartbeat(timeout=10)
            assert (
                hb is not None and hb.get_signed() is False
            )  # (it holds no key: signed frames read as such)
            gcs.mav.command_long_send(
                1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
            assert gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3) is None
        finally:
            gcs.close()
        logs = run("logs", "--no-color", "sitl").stdout
        assert "signing: refused a message from tcp:" in logs
    finally:
        if truth is not None:
            truth.close()
        subprocess.run([*cmd, "down", "-v", "--rmi", "all", "--timeout", "20"], cwd=REPO, env=env,
                       capture_output=True, timeout=300)  # fmt: skip
