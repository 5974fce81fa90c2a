"""Training on a real Ray cluster: two Ray nodes on this host (a head and a worker, one CPU each), the
environment actors spread over both; one actor's process killed mid-run; training goes on to the end."""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import free_tcp_port, wait_until

RAY = str(Path(sys.executable).with_name("ray"))

# Ray nodes take tens of seconds to start, more under load: the safety net is raised (no time asserted)
pytestmark = pytest.mark.timeout(900)


# Ray's token authentication, as a cluster should run: one token for every node and for the driver
AUTH = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_DISABLE_USAGE_STATS": "1"}


def _node(args: list[str], temp_dir: str) -> subprocess.Popen:
    """`ray start ... --block` in a session of its own, so that stopping it stops this node only (`ray stop`
    would stop every Ray on the machine, another test run's included)."""
    env = {**os.environ, **AUTH}
    return subprocess.Popen(
        [RAY, "start", "--block", "--num-cpus=1", "--disable-usage-stats", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        cwd=temp_dir,
    )


def _stop(node: subprocess.Popen) -> None:
    try:
        os.killpg(node.pid, signal.SIGTERM)
        node.wait(timeout=30)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        os.killpg(node.pid, signal.SIGKILL)


def _parent(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return 1


def _actor_pids(nodes: list[subprocess.Popen]) -> list[int]:
    """The environment actors' processes that descend from these nodes (not another test run's)."""
    ours = {node.pid for node in nodes}
    out = subprocess.run(["pgrep", "-f", "ray::_ActorHost"], capture_output=True, text=True)
    pids = []
    for pid in map(int, out.stdout.split()):
        p = pid
        while p > 1 and p not in ours:
            p = _parent(p)
        if p in ours:
            pids.append(pid)
    return pids


@pytest.fixture
def two_node_cluster(monkeypatch):
    for key, value in AUTH.items():
        monkeypatch.setenv(key, value)  # `ray status` and the training process

    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must stay short
    port = free_tcp_port()
    head = _node(
        [
            "--head",
            f"--port={port}",
            "--include-dashboard=false",
            f"--ray-client-server-port={free_tcp_port()}",
            f"--temp-dir={temp_dir}",
        ],
        temp_dir,
    )
    address = f"127.0.0.1:{port}"
    nodes = [head]
    try:
        wait_until(
            lambda: (
                subprocess.run([RAY, "status", f"--address={address}"], capture_output=True).returncode == 0
            ),
            90,
            "the Ray head",
            every_s=1.0,
        )
        nodes.append(_node([f"--address={address}"], temp_dir))

        def two_nodes():
            out = subprocess.run([RAY, "status", f"--address={address}"], capture_output=True, text=True)
            return out.stdout.count("node_") >= 2

        wait_until(two_nodes, 90, "the second Ray node to join", every_s=1.0)
        yield address, nodes
    finally:
        for node in reversed(nodes):
            _stop(node)


def test_training_spreads_its_actors_over_two_nodes_and_survives_a_killed_actor(two_node_cluster, tmp_path):
    """`skytrack train --address` in a process of its own (as a user runs it; a fresh Ray driver)."""
    address, nodes = two_node_cluster
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "skytrack",
        "train",
        "--address",
        address,
        "--run-dir",
        str(run),
        "--no-progress",
    ]
    cmd += ["--scenario", "car-straight", "--tracker", "kcf", "--episode-s", "2", "--num-envs", "2"]
    cmd += [
        "--actor-steps",
        "32",
        "--total-timesteps",
        "1500",
        "--learning-starts",
        "100",
        "--buffer-size",
        "2000",
    ]
    cmd += ["--seq-len", "8", "--batch-size", "4", "--checkpoint-every", "10000"]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    output: list[str] = []
    reader = threading.Thread(target=lambda: output.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        episodes = run / "episodes.csv"
        # the run is under way: both actors up, and episodes written
        wait_until(
            lambda: (
                len(_actor_pids(nodes)) == 2
                and episodes.exists()
                and len(episodes.read_text().splitlines()) > 2
            ),
            180,
            "two actors flying",
        )
        killed = _actor_pids(nodes)[0]
        os.kill(killed, signal.SIGKILL)
        assert proc.wait(timeout=300) == 0, "".join(output[-40:])
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(5)
    text = "".join(output)
    print(f"{time.monotonic() - start:.0f} s; killed actor pid {killed}")
    assert "2 actors on 2 Ray node(s)" in text, text[-3000:]  # one actor on each node
    assert f"died (pid {killed}); Ray restarted it" in text, text[-3000:]
    assert "trained 1500 steps" in text and "on 2 node(s), 1 actor restart(s)" in text, text[
        -3000:
    ]  # to the end
    assert (run / "flight_dqn.pt").is_file()


def test_an_unreachable_ray_address_fails_at_start_with_the_address(tmp_path):
    from skytrack.training.ray_actors import RayError, connect

    port = free_tcp_port()  # nothing listens there
    with pytest.raises(RayError, match=f"127.0.0.1:{port}.*unreachable"):
        connect(f"127.0.0.1:{port}")


def test_eval_tracker_as_ray_tasks_gives_the_one_process_figures(tmp_path):
    """`eval tracker --jobs 2` tracks the sequences as Ray tasks: the same boxes, so the same AUC and P@20."""
    import json

    from typer.testing import CliRunner

    from skytrack.cli import app
    from tests.test_tracker_eval import _frames, _write_gt

    for name, n in (("SeqA", 20), ("SeqB", 15)):
        _write_gt(
            tmp_path / "data" / name / "groundtruth_rect.txt", _frames(tmp_path / "data" / name / "img", n=n)
        )
    reports = []
    for jobs in ("1", "2"):
        out = tmp_path / f"r{jobs}.json"
        args = ["eval", "tracker", "--data", str(tmp_path / "data"), "--tracker", "csrt", "--tracker", "kcf"]
        result = CliRunner().invoke(app, [*args, "--jobs", jobs, "--json", str(out)])
        assert result.exit_code == 0, result.output
        reports.append(json.loads(out.read_text()))
    for name in ("csrt", "kcf"):
        one, two = (r["trackers"][name] for r in reports)
        assert (one["auc"], one["precision20"], one["mean_iou"]) == (
            two["auc"],
            two["precision20"],
            two["mean_iou"],
        )
        assert set(two["sequences"]) == {"SeqA", "SeqB"}


def test_train_refuses_an_unreachable_address_before_any_actor_starts(tmp_path):
    from typer.testing import CliRunner

    from skytrack.cli import app

    port = free_tcp_port()
    r = CliRunner().invoke(app, ["train", "--address", f"127.0.0.1:{port}", "--run-dir", str(tmp_path)])
    assert r.exit_code == 2 and f"127.0.0.1:{port}" in r.output and "unreachable" in r.output
