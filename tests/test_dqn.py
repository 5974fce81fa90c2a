"""The flight DQN: network shape, sequence replay memory, and a tiny training run with checkpoint and
resume."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from skytrack.agent.flight import N_FLIGHT_ACTIONS, ObservationBuilder
from skytrack.agent.qnet import RecurrentQNetwork
from skytrack.agent.replay import SequenceReplayMemory
from skytrack.cli import app
from skytrack.training.actor import linear_schedule


def test_network_is_lstm64_dense32_q():
    q = RecurrentQNetwork(ObservationBuilder.SIZE, N_FLIGHT_ACTIONS)
    assert q.lstm.hidden_size == 64
    assert [m.out_features for m in q.head if isinstance(m, torch.nn.Linear)] == [32, N_FLIGHT_ACTIONS]
    out, (h, c) = q(torch.zeros(3, 5, ObservationBuilder.SIZE))
    assert out.shape == (3, 5, N_FLIGHT_ACTIONS) and h.shape == (1, 3, 64)
    # (1 - done) resets the state: a done env starts from zeros again
    state = (torch.ones(1, 2, 64), torch.ones(1, 2, 64))
    q1, _ = q.step(torch.zeros(2, ObservationBuilder.SIZE), state, torch.tensor([1.0, 0.0]))
    q0, _ = q.step(torch.zeros(2, ObservationBuilder.SIZE), q.initial_state(2), torch.zeros(2))
    assert torch.allclose(q1[0], q0[0]) and not torch.allclose(q1[1], q0[1])


def test_replay_memory_sequences_masks_and_clipping():
    m = SequenceReplayMemory(capacity=40, obs_size=2, seq_len=4, n_streams=2, seed=0)
    for t in range(30):
        for s in range(2):
            m.add(s, [s, t], t % 3, 5.0 if t % 2 else -5.0, [s, t + 1], done=(t == 10), terminal=(t == 10))
    assert len(m) == 40  # 20 per stream, oldest overwritten
    b = m.sample(64)
    assert b["obs"].shape == (64, 4, 2) and set(np.unique(b["rewards"])) <= {-1.0, 1.0}
    for obs, mask in zip(b["obs"], b["mask"]):
        assert len(set(obs[:, 0])) == 1  # one environment's stream per window
        t = obs[:, 1]
        assert np.all(np.diff(t) == 1)  # consecutive steps, never across the write head
        if 10 in t[:-1]:
            after = np.nonzero(t > 10)[0]
            assert mask[after].sum() == 0 and mask[t <= 10].all()


def test_replay_memory_state_round_trips():
    a = SequenceReplayMemory(capacity=40, obs_size=2, seq_len=4, n_streams=2, seed=0)
    for t in range(25):
        a.add(t % 2, [t, 0], t % 3, 0.5, [t + 1, 0], done=False, terminal=False)
    b = SequenceReplayMemory(capacity=40, obs_size=2, seq_len=4, n_streams=2, seed=99)
    b.load_state_dict(a.state_dict())
    assert len(b) == len(a)
    x, y = a.sample(8), b.sample(8)  # same contents, same sampling stream
    assert all(np.array_equal(x[k], y[k]) for k in x)
    with pytest.raises(ValueError, match="does not fit"):
        SequenceReplayMemory(capacity=80, obs_size=2, seq_len=4, n_streams=2).load_state_dict(a.state_dict())


def test_epsilon_schedule():
    assert linear_schedule(1.0, 0.05, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.05, 100, 50) == pytest.approx(0.525)
    assert linear_schedule(1.0, 0.05, 100, 1000) == 0.05


def test_training_smoke_checkpoint_and_resume(tmp_path):
    common = [
        "train",
        "--run-dir",
        str(tmp_path),
        "--scenario",
        "car-straight",
        "--num-envs",
        "1",
        "--episode-s",
        "3",
        "--learning-starts",
        "60",
        "--buffer-size",
        "500",
        "--seq-len",
        "8",
        "--batch-size",
        "4",
        "--target-network-frequency",
        "50",
        "--checkpoint-every",
        "100",
    ]
    r = CliRunner().invoke(app, common + ["--total-timesteps", "205"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "flight_dqn.pt").exists()
    for fig in ("figure6_lr_loss.png", "figure7_q_values.png", "figure8_epsilon_memory.png"):
        assert (tmp_path / "plots" / fig).stat().st_size > 1000
    rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    assert rows and set(rows[0]) == {
        "episode",
        "time_step",
        "duration_s",
        "epsilon",
        "total_reward",
        "avg_max_q",
        "avg_loss",
        "mode",
    }
    assert list((tmp_path / "tensorboard").iterdir())
    ckpts = sorted((tmp_path / "checkpoints").glob("*.pt"))
    assert ckpts
    assert (tmp_path / "checkpoints" / "replay_memory.pt").exists()  # the latest checkpoint's replay memory
    before = len(rows)
    r = CliRunner().invoke(app, common + ["--total-timesteps", "300", "--resume", str(ckpts[-1])])
    assert r.exit_code == 0, r.output
    assert "trained 300 steps" in r.output and "starts empty" not in r.output
    rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    numbers = [int(row["episode"]) for row in rows]
    assert (
        numbers == list(range(1, len(numbers) + 1)) and len(numbers) > before
    )  # the count goes on after resume


def test_training_can_start_from_given_weights(tmp_path):
    """--init fine-tunes: the run starts from those weights (with no learning steps, it ends on them)."""
    import torch

    common = [
        "train",
        "--scenario",
        "car-straight",
        "--num-envs",
        "1",
        "--episode-s",
        "2",
        "--buffer-size",
        "500",
        "--seq-len",
        "8",
        "--batch-size",
        "4",
        "--checkpoint-every",
        "1000",
        "--total-timesteps",
        "40",
    ]
    first = tmp_path / "a"
    r = CliRunner().invoke(
        app, common + ["--run-dir", str(first), "--learning-starts", "1000", "--seed", "3"]
    )
    assert r.exit_code == 0, r.output
    second = tmp_path / "b"
    r = CliRunner().invoke(
        app,
        common
        + [
            "--run-dir",
            str(second),
            "--learning-starts",
            "1000",
            "--seed",
            "4",
            "--init",
            str(first / "flight_dqn.pt"),
            "--start-e",
            "0.0",
        ],
    )
    assert r.exit_code == 0, r.output
    a, b = torch.load(first / "flight_dqn.pt"), torch.load(second / "flight_dqn.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    r = CliRunner().invoke(
        app, common + ["--run-dir", str(tmp_path / "c"), "--init", str(tmp_path / "missing.pt")]
    )
    assert r.exit_code != 0 and "missing.pt" in r.output


def test_training_with_the_pid_demonstrating(tmp_path):
    """--expert pid: every stored step carries the PID's action, and the margin loss trains on them."""
    from skytrack.training.env import EnvConfig, TrackingEnv

    env = TrackingEnv(
        EnvConfig(scenario="car-straight", tracker="kcf", episode_s=2.0, image_scale=0.5, expert="pid")
    )
    try:
        _, info = env.reset(seed=0)
        seen = {info["expert_action"]}
        for _ in range(45):  # following the demonstrator: it asks for more than one kind of change
            *_, info = env.step(info["expert_action"])
            seen.add(info["expert_action"])
        assert seen <= set(range(N_FLIGHT_ACTIONS)) and len(seen) > 1
    finally:
        env.close()
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--run-dir",
            str(tmp_path),
            "--scenario",
            "car-straight",
            "--num-envs",
            "1",
            "--episode-s",
            "2",
            "--learning-starts",
            "40",
            "--buffer-size",
            "500",
            "--seq-len",
            "8",
            "--batch-size",
            "4",
            "--total-timesteps",
            "250",
            "--expert",
            "pid",
            "--expert-steps",
            "100",
            "--start-e",
            "0.0",
            "--end-e",
            "0.0",
        ],
    )
    assert r.exit_code == 0, r.output
    modes = [row["mode"] for row in csv.DictReader(open(tmp_path / "episodes.csv"))]
    assert modes[0] == "expert" and modes[-1] == "greedy", modes
    r = CliRunner().invoke(app, ["train", "--run-dir", str(tmp_path), "--expert", "human"])
    assert r.exit_code != 0 and "unknown expert" in r.output


def test_the_privileged_teacher_keeps_the_target_centred_through_its_own_labels():
    """--expert follow: one discrete action a frame towards the teacher's command follows a car that
    drives off,
    keeping it in view and near the frame centre (it knows the true target; the student never sees that)."""
    from skytrack.training.env import EnvConfig, TrackingEnv

    env = TrackingEnv(
        EnvConfig(scenario="car-straight", tracker="kcf", episode_s=8.0, image_scale=0.5, expert="follow")
    )
    try:
        _, info = env.reset(seed=0)
        errors = []
        start = info["drone"]
        while True:
            _, _, terminated, truncated, info = env.step(info["expert_action"])
            assert info["in_view"] and not terminated
            x, y, w, h = info["truth_box"]
            errors.append(
                math.hypot((x + w / 2) / (env.width / 2) - 1, (y + h / 2) / (env.height / 2) - 1)
                / math.sqrt(2)
            )
            if truncated:
                break
        moved = math.dist(start[:2], info["drone"][:2])
        assert moved > 20.0, moved  # it followed the car, not hovered
        assert sum(errors) / len(errors) < 0.1, sum(errors) / len(errors)
        assert abs(info["drone"][2] - env.config.altitude_m) < 2.0
    finally:
        env.close()


def test_the_shipped_flight_weights_follow_a_car_through_the_project_tracker():
    """agent/weights/flight_dqn.pt, greedy, through the dqn tracker at 640x480 as evaluated: a car that drives
    off from the standoff stays in view and near the frame centre, at the altitude it was trained to hold."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("dqn", "car-straight", 0, duration_s=12.0, tracker="cf-dqn")
    m = trace.metrics()
    assert m["in_view_fraction"] == 1.0 and not m["crashes"], m
    assert m["mean_center_error"] < 0.1, m
    assert 20.0 < trace.drone[-1][2] < 30.0, trace.drone[-1]
    assert math.dist(trace.drone[0][:2], trace.drone[-1][:2]) > 20.0  # it followed, not hovered


def test_the_shipped_residual_weights_centre_a_car_better_than_the_pid_alone():
    """agent/weights/flight_dqn_residual.pt on the PID, through the default tracker as evaluated: the car
    stays in view and nearer the frame centre than under the PID alone on the same run."""
    from skytrack.training.closed_loop import run_episode

    residual = run_episode("dqn-residual", "car-straight", 0, duration_s=12.0).metrics()
    pid = run_episode("pid", "car-straight", 0, duration_s=12.0).metrics()
    assert residual["in_view_fraction"] == 1.0 and not residual["crashes"], residual
    assert residual["mean_center_error"] < pid["mean_center_error"], (residual, pid)


def test_dqn_policy_flies_its_weights_in_closed_loop(tmp_path):
    import torch

    from skytrack.agent.flight import N_FLIGHT_ACTIONS, ObservationBuilder, Telemetry
    from skytrack.agent.policies import DqnPolicy
    from skytrack.agent.qnet import RecurrentQNetwork
    from skytrack.training.closed_loop import run_episode

    weights = tmp_path / "flight.pt"
    torch.manual_seed(0)
    torch.save(RecurrentQNetwork(ObservationBuilder.SIZE, N_FLIGHT_ACTIONS).state_dict(), weights)
    policy = DqnPolicy(640, 480, weights)
    tel = Telemetry((0.0, 0.0, 0.0), 25.0, 0.0, 0.0, 0.0, 0.0)
    first = policy.act((300, 220, 40, 40), 1.0, tel)
    second = policy.act((300, 220, 40, 40), 1.0, tel)
    for a, b in ((first.forward, second.forward), (first.right, second.right), (first.down, second.down)):
        assert abs(a - b) <= 0.25 + 1e-9  # one discrete change a frame
    trace = run_episode("dqn", "car-straight", 0, duration_s=2.0, weights=weights)
    assert len(trace.times) >= 55 and not trace.crashed


def test_dqn_policy_that_keeps_descending_stops_at_its_altitude_band(tmp_path):
    """A network that always picks DOWN (as the shipped one did for 45 s after losing a car in a gust) sinks
    at 25 m, but below the band's floor its command no longer descends, and further below it climbs."""
    from skytrack.agent.flight import FlightAction, Telemetry
    from skytrack.agent.policies import ALTITUDE_BAND_M, DqnPolicy

    policy = DqnPolicy(640, 480, _always(tmp_path, FlightAction.DOWN), altitude_m=25.0)

    def at(altitude: float):
        return policy.act(None, 0.0, Telemetry((0.0, 0.0, 0.0), altitude, 0.0, 0.0, 0.0, 0.0))

    assert [at(25.0).down for _ in range(3)] == pytest.approx([0.25, 0.5, 0.75])  # it does sink
    floor = 25.0 - ALTITUDE_BAND_M
    assert at(floor - 0.01).down <= 0.0  # not below the band
    climbing = at(floor - 3.0).down
    assert climbing < -1.0  # well below: back up
    assert at(floor + 1.0).down == pytest.approx(climbing + 0.25)  # back inside: its own steps again


def test_training_with_ray_actors_is_the_same_for_a_seed(tmp_path):
    """Two Ray actors fly rounds while the learner learns; weights change at set steps,
    so two
    runs of a seed end on the same weights and episodes whatever the timing."""
    common = [
        "train",
        "--scenario",
        "car-straight",
        "--num-envs",
        "2",
        "--episode-s",
        "2",
        "--learning-starts",
        "40",
        "--buffer-size",
        "600",
        "--seq-len",
        "8",
        "--batch-size",
        "4",
        "--total-timesteps",
        "300",
        "--target-network-frequency",
        "60",
        "--checkpoint-every",
        "1000",
        "--tracker",
        "kcf",
    ]
    runs = []
    for name in ("a", "b"):
        r = CliRunner().invoke(app, common + ["--run-dir", str(tmp_path / name)])
        assert r.exit_code == 0, r.output
        assert "trained 300 steps" in r.output
        runs.append(tmp_path / name)
    a, b = (torch.load(run / "flight_dqn.pt") for run in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    first = torch.load(runs[0] / "flight_dqn.pt")
    fresh = RecurrentQNetwork(ObservationBuilder.SIZE, N_FLIGHT_ACTIONS).state_dict()
    assert not all(torch.equal(first[k], fresh[k]) for k in fresh)  # it learned
    rows = [list(csv.DictReader(open(run / "episodes.csv"))) for run in runs]
    assert rows[0] == rows[1] and len(rows[0]) >= 4


def test_an_actor_that_fails_stops_the_run_with_its_traceback(tmp_path):
    from skytrack.training.dqn import Args, train
    from skytrack.training.ray_actors import RayError

    with pytest.raises(RayError, match="actor 0 (.|\n)*no-such-scenario"):
        train(
            Args(
                run_dir=tmp_path,
                scenarios=("no-such-scenario",),
                num_envs=2,
                total_timesteps=100,
                progress=False,
            )
        )


def _always(tmp_path, action):
    """Weights of a network that always picks `action`."""
    import torch

    from skytrack.agent.flight import N_FLIGHT_ACTIONS, ObservationBuilder
    from skytrack.agent.qnet import RecurrentQNetwork

    state = RecurrentQNetwork(ObservationBuilder.SIZE, N_FLIGHT_ACTIONS).state_dict()
    state["head.2.weight"].zero_()
    state["head.2.bias"].zero_()
    state["head.2.bias"][action] = 1.0
    path = tmp_path / f"always{int(action)}.pt"
    torch.save(state, path)
    return path


def test_a_residual_policy_that_holds_flies_the_pid_and_its_offset_is_bounded_and_leaks(tmp_path):
    """With base pid the network's actions step an offset to the PID's command: a network that always holds
    flies exactly the PID; one that always pushes forward adds at most RESIDUAL_MAX, the offset leaks back
    to zero once it holds again, and it is zero while the target is lost."""
    from skytrack.agent.flight import (
        RESIDUAL_LEAK,
        RESIDUAL_MAX,
        FlightAction,
        Telemetry,
        VelocityCommand,
        residual_offset,
    )
    from skytrack.agent.policies import DqnPolicy, PidVisualServo

    tel = Telemetry((1.0, 0.5, 0.0), 24.0, 0.0, 0.0, 0.3, 0.0)
    boxes = [(300 + 7 * k, 200 + 3 * k, 40, 30) for k in range(20)]
    holding = DqnPolicy(640, 480, _always(tmp_path, FlightAction.HOLD), 25.0, base="pid")
    pid = PidVisualServo(640, 480, 25.0)
    for box in boxes:
        assert holding.act(box, 1.0, tel) == pid.act(box, 1.0, tel)

    pushing = DqnPolicy(640, 480, _always(tmp_path, FlightAction.FORWARD), 25.0, base="pid")
    pid.reset()
    for box in boxes:
        flown, base = pushing.act(box, 1.0, tel), pid.act(box, 1.0, tel)
        assert 0.0 < flown.forward - base.forward <= RESIDUAL_MAX[0] + 1e-9
        assert (flown.right, flown.yaw_rate) == (base.right, base.yaw_rate)
    assert pushing.offset.forward == pytest.approx(RESIDUAL_LEAK * RESIDUAL_MAX[0])  # saturated
    offset = pushing.offset
    for _ in range(30):
        offset = residual_offset(offset, FlightAction.HOLD)
    assert 0.0 < offset.forward < 0.5 * pushing.offset.forward  # a second of holding: below half
    # the target lost: no offset, the PID's own coasting flies the occlusion
    assert pushing.act(None, 0.0, tel) == pid.act(None, 0.0, tel) and pushing.offset == VelocityCommand()


def test_training_with_a_base_controller_labels_the_offset_towards_the_teacher(tmp_path):
    """In the residual environment the observation carries the offset the actions step (not the command
    flown), HOLD flies the PID exactly, and the teacher's labels move the offset towards its command."""
    from skytrack.agent.flight import FlightAction, expert_action, minus
    from skytrack.training.env import EnvConfig, TrackingEnv

    config = EnvConfig(scenario="car-straight", base="pid", expert="follow", setup="hot", episode_s=3)
    env = TrackingEnv(config)
    try:
        obs, info = env.reset(seed=2)
        for _ in range(30):
            base = env._base_command
            assert info["expert_action"] == expert_action(env.offset, minus(env.follow_command(), base))
            obs, _, _, _, info = env.step(FlightAction.HOLD)
            assert env.command == base.clipped() and env.offset.forward == 0.0
            assert obs[-4:].tolist() == [0.0, 0.0, 0.0, 0.0]  # the offset, not the PID's command
        env.step(FlightAction.RIGHT)
        # the PID never commands sideways: the command's right is the offset's
        assert env.offset.right > 0 and env.command.right == pytest.approx(env.offset.right)
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown base"):
        TrackingEnv(EnvConfig(scenario="car-straight", base="lqr"))
