"""The flight agent's observation, actions, reward and training environment; closed-loop evaluation."""

from __future__ import annotations

import json
import math

import pytest
from gymnasium.utils.env_checker import check_env
from typer.testing import CliRunner

from skytrack.agent.flight import (
    HISTORY,
    FlightAction,
    ObservationBuilder,
    RewardConfig,
    Telemetry,
    VelocityCommand,
    box_features,
    reward,
)
from skytrack.cli import app
from skytrack.training.closed_loop import TRACKER_STATES, drift_counts, tracker_state

W, H = 640, 480


def test_where_the_time_went_tells_the_trackers_drift_from_its_misses():
    car = (100.0, 100.0, 40.0, 20.0)
    assert tracker_state((110.0, 105.0, 40.0, 20.0), 0.9, car, True, True) == "tracked"
    # confident, but on something else: beside the car, or with the car hidden or out of the frame
    assert tracker_state((300.0, 300.0, 40.0, 20.0), 0.9, car, True, True) == "on_other"
    assert tracker_state((110.0, 105.0, 40.0, 20.0), 0.9, None, False, True) == "on_other"
    assert tracker_state((110.0, 105.0, 40.0, 20.0), 0.9, None, False, False) == "on_other"
    # the tracker reports the target gone (confidence 0)
    assert tracker_state((110.0, 105.0, 40.0, 20.0), 0.0, car, True, True) == "missed"
    assert tracker_state(None, 0.0, None, False, True) == "hidden"
    assert tracker_state(None, 0.0, None, False, False) == "out_of_frame"
    assert set(TRACKER_STATES) == {"tracked", "on_other", "missed", "hidden", "out_of_frame"}


def test_drifts_are_counted_with_the_re_detection_jumps_that_began_them():
    """A drift is a frame on something else right after one on the target; it began at a re-detection when
    the tracker jumped at that frame. A jump is onto the target when its frame is tracked."""
    states = ["tracked", "on_other", "on_other", "tracked", "missed", "on_other", "tracked", "on_other"]
    jumped = [False, True, False, True, False, False, False]  # (a trace one frame short: not jumped)
    assert drift_counts(states, jumped) == {
        "drifts": 2,  # frames 1 and 7 (frame 5 follows a miss: the tracker had already lost the target)
        "drifts_at_redetection": 1,  # frame 1's
        "redetections": 2,
        "redetections_onto_target": 1,  # frame 3's
    }
    assert drift_counts(["on_other"], []) == {
        "drifts": 0,
        "drifts_at_redetection": 0,
        "redetections": 0,
        "redetections_onto_target": 0,
    }


def test_reward_on_hand_made_cases():
    cfg = RewardConfig()
    dw, dh = cfg.desired_size[0] * W, cfg.desired_size[1] * H
    perfect = (W / 2 - dw / 2, H / 2 - dh / 2, dw, dh)
    assert reward(perfect, W, H) == pytest.approx(cfg.w_centre + cfg.w_iou + cfg.w_inside)
    corner = (0, 0, dw, dh)
    assert reward(corner, W, H) < 0
    assert reward(None, W, H) == -1.0
    # same size, nearer the centre: more reward; always within [-1, 1]
    assert reward((W / 2, H / 2, dw, dh), W, H) > reward((W / 2 + 150, H / 2, dw, dh), W, H)
    for box in [(0, 0, 1, 1), (-1e4, -1e4, 1e5, 1e5), (W / 2 - 5, H / 2 - 5, 10, 10)]:
        assert -1.0 <= reward(box, W, H) <= 1.0


def test_velocity_actions_change_by_a_quarter_and_clip():
    c = VelocityCommand()
    c = (
        c.apply(FlightAction.FORWARD)
        .apply(FlightAction.FORWARD)
        .apply(FlightAction.LEFT)
        .apply(FlightAction.UP)
    )
    assert (c.forward, c.right, c.down) == (0.5, -0.25, -0.25)
    for _ in range(200):
        c = c.apply(FlightAction.FORWARD)
    assert c.forward == 12.0
    assert c.apply(FlightAction.HOLD) == c


def test_expert_action_steps_towards_the_demonstrators_command():
    from skytrack.agent.flight import YAW_RATE_STEP, expert_action

    now = VelocityCommand(1.0, 0.0, 0.0, 0.0)
    assert expert_action(now, VelocityCommand(1.1, 0.0, 0.0, 0.0)) == FlightAction.HOLD  # within half a step
    assert expert_action(now, VelocityCommand(3.0, 0.0, 0.0, 0.0)) == FlightAction.FORWARD
    assert expert_action(now, VelocityCommand(0.0, 0.0, 0.0, 0.0)) == FlightAction.BACK
    assert expert_action(now, VelocityCommand(1.0, -0.6, 0.0, 0.0)) == FlightAction.LEFT
    assert expert_action(now, VelocityCommand(1.0, 0.0, -0.5, 0.0)) == FlightAction.UP
    # the largest change in steps wins: yaw 3 steps against forward 2 steps
    assert expert_action(now, VelocityCommand(1.5, 0.0, 0.0, 3 * YAW_RATE_STEP)) == FlightAction.YAW_RIGHT
    # a demonstrator beyond the limits asks only for what the actions can reach
    top = VelocityCommand(0.0, 0.0, 2.0, 0.0)
    assert expert_action(top, VelocityCommand(0.0, 0.0, 9.0, 0.0)) == FlightAction.HOLD


def test_observation_has_history_telemetry_and_no_truth():
    assert box_features(None, 0.0, W, H).tolist() == [0, 0, 0, 0, 0, 1]
    f = box_features((W / 2 - 10, H / 2 - 10, 20, 20), 0.8, W, H)
    assert f[:2] == pytest.approx([0, 0]) and f[4] == pytest.approx(0.8)
    build = ObservationBuilder(W, H)
    tel = Telemetry((1.0, 0.0, 0.0), 20.0, 0.0, 0.0, math.pi / 2, 0.0)
    obs1 = build((0, 0, 10, 10), 1.0, tel, VelocityCommand())
    obs2 = build((W - 10, H - 10, 10, 10), 1.0, tel, VelocityCommand(forward=6.0))
    assert obs1.shape == obs2.shape == (ObservationBuilder.SIZE,)
    assert obs2[0] > 0.9 and obs2[6] < -0.9  # newest box first, the previous one after it
    # flying north while facing east: body velocity is to the left (-right)
    tel_at = 6 * HISTORY
    assert obs2[tel_at] == pytest.approx(0.0, abs=1e-6) and obs2[tel_at + 1] == pytest.approx(-1.0 / 12.0)
    assert obs2[-4] == pytest.approx(0.5)


@pytest.fixture(scope="module")
def env():
    from skytrack.training.env import EnvConfig, TrackingEnv

    e = TrackingEnv(EnvConfig(scenario="car-straight", episode_s=3.0))
    yield e
    e.close()


def test_gymnasium_check_env_passes(env):
    check_env(env, skip_render_check=True)


def test_episode_steps_and_truncates(env):
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and info["visible_fraction"] > 0.5
    rewards, done = [], False
    for _ in range(200):
        obs, r, terminated, truncated, info = env.step(FlightAction.HOLD)
        rewards.append(r)
        if terminated or truncated:
            done = True
            break
    assert done and truncated and not info["crashed"]
    assert all(-1.0 <= r <= 1.0 for r in rewards) and len(rewards) >= 80


def test_an_environment_over_several_scenarios_draws_one_per_episode():
    from skytrack.training.env import EnvConfig, TrackingEnv

    env = TrackingEnv(
        EnvConfig(scenario=("car-straight", "pedestrian-walk"), tracker="kcf", episode_s=1.0, image_scale=0.5)
    )
    try:
        seen = set()
        for seed in range(6):
            env.reset(seed=seed)
            seen.add(env.sim.scenario.name)
        assert seen == {"car-straight", "pedestrian-walk"}
    finally:
        env.close()


def test_closed_loop_command_writes_json_and_plots(tmp_path):
    out = tmp_path / "cl.json"
    r = CliRunner().invoke(
        app,
        [
            "eval",
            "closed-loop",
            "--scenario",
            "car-straight",
            "--seed",
            "1",
            "--policy",
            "oracle",
            "--duration",
            "4",
            "--json",
            str(out),
            "--plots",
            str(tmp_path / "plots"),
        ],
    )
    assert r.exit_code == 0, r.output
    report = json.loads(out.read_text())
    o = report["overall"]
    for key in (
        "in_view_fraction",
        "in_frame_fraction",
        "mean_center_error",
        "box_size_error",
        "time_to_first_loss_s",
        "crashes",
        "geofence_breaches",
    ):
        assert key in o
    assert o["in_view_fraction"] > 0.9 and o["crashes"] == 0
    assert o["in_frame_fraction"] >= o["in_view_fraction"]  # what is seen is in the frame
    where = [o[f"time_{state}"] for state in TRACKER_STATES]
    assert sum(where) == pytest.approx(1.0) and o["time_tracked"] > 0.9  # the oracle's camera sees the car
    assert 0 <= o["drifts_at_redetection"] <= o["drifts"]
    assert 0 <= o["redetections_onto_target"] <= o["redetections"]
    assert "car-straight/seed1" in report["runs"]
    assert list((tmp_path / "plots").glob("*.png"))


def test_closed_loop_runs_in_parallel_processes_measure_the_same(tmp_path):
    """--jobs 2 flies the same lockstep runs in two processes: the figures are those of one process."""
    reports = []
    for jobs in ("1", "2"):
        out = tmp_path / f"cl{jobs}.json"
        r = CliRunner().invoke(
            app,
            [
                "eval",
                "closed-loop",
                "--scenario",
                "car-straight",
                "--seed",
                "1",
                "--seed",
                "2",
                "--policy",
                "pid",
                "--tracker",
                "kcf",
                "--duration",
                "3",
                "--jobs",
                jobs,
                "--json",
                str(out),
            ],
        )
        assert r.exit_code == 0, r.output
        reports.append(json.loads(out.read_text()))
    assert reports[0]["runs"] == reports[1]["runs"] and len(reports[0]["runs"]) == 2


def test_closed_loop_refuses_unknown_policy():
    r = CliRunner().invoke(app, ["eval", "closed-loop", "--policy", "bogus"])
    assert r.exit_code == 2 and "unknown policy" in r.output


@pytest.mark.parametrize(
    "args",
    [
        ["eval", "closed-loop", "--tracker", "bogus"],
        ["train", "--tracker", "bogus"],
        ["bench", "train", "--tracker", "bogus"],
        ["train", "--num-envs", "0"],
        ["bench", "train", "--workers", "0"],
        ["bench", "train", "--workers", "one,two"],
        ["eval", "closed-loop", "--jobs", "0"],
        ["train", "--setup", "bogus"],
        ["train", "--base", "bogus"],
        ["train", "--approach", "bogus"],
        ["eval", "closed-loop", "--approach", "bogus"],
        ["train", "--scenario", "bogus"],
        ["bench", "train", "--setup", "bogus"],
    ],
)
def test_training_and_evaluation_refuse_bad_options_before_they_start(args, tmp_path):
    r = CliRunner().invoke(app, args + (["--run-dir", str(tmp_path / "run")] if args[0] == "train" else []))
    assert r.exit_code == 2, r.output
    named = ("bogus", "Invalid value", "num_envs must be at least 1", "--workers")
    assert any(text in r.output for text in named), r.output
    assert not (tmp_path / "run").exists()


def test_a_hot_reset_starts_where_the_flown_set_up_ends():
    """setup="hot" (training's default): in the air behind the target, still, the target in view; same
    standoff."""
    from skytrack.training.env import EnvConfig, TrackingEnv

    ends = {}
    for setup in ("fly", "hot"):
        env = TrackingEnv(
            EnvConfig(scenario="car-turns", tracker="kcf", episode_s=1.0, image_scale=0.5, setup=setup)
        )
        try:
            _, info = env.reset(seed=4)
            s = env.sim.vehicle.state()
            assert info["visible_fraction"] > 0.5 and env.sim.autopilot.mode.name == "OFFBOARD"
            assert math.hypot(*s.velocity) < 0.3
            ends[setup] = (info["drone"], env.sim.time_s)
        finally:
            env.close()
    (fly, t_fly), (hot, t_hot) = ends["fly"], ends["hot"]
    assert math.dist(fly, hot) < 0.5, ends
    assert t_hot < t_fly / 3  # the flown set-up's climb is skipped
    with pytest.raises(ValueError, match="unknown setup"):
        TrackingEnv(EnvConfig(scenario="car-turns", setup="teleport"))


def test_an_anywhere_approach_selects_the_target_from_a_drawn_point_facing_it():
    """approach="anywhere" (a user hovering near the target): the set-up point is drawn per seed around the
    target, within the bounds, facing it, with the target in view; the same seed draws the same point."""
    from skytrack.sim.geometry import wrap_pi
    from skytrack.training.env import (
        ANYWHERE_BEARING_DEG,
        ANYWHERE_RANGE,
        ANYWHERE_VISIBLE,
        EnvConfig,
        TrackingEnv,
        standoff_m,
    )

    def start(seed: int) -> tuple[tuple, float, float]:
        env = TrackingEnv(
            EnvConfig(
                scenario="car-straight",
                tracker="kcf",
                episode_s=1.0,
                image_scale=0.5,
                setup="hot",
                approach="anywhere",
            )
        )
        try:
            _, info = env.reset(seed=seed)
            assert info["visible_fraction"] >= ANYWHERE_VISIBLE
            t, s = env.primary(), env.sim.vehicle.state()
            to_target = math.atan2(t.east - s.position[1], t.north - s.position[0])
            assert abs(wrap_pi(s.euler[2] - to_target)) < math.radians(5)  # it faces the target
            distance = math.hypot(t.north - s.position[0], t.east - s.position[1]) / standoff_m(25.0)
            assert ANYWHERE_RANGE[0] - 0.1 < distance < ANYWHERE_RANGE[1] + 0.1
            side = abs(math.degrees(wrap_pi(to_target - t.yaw)))
            assert side <= ANYWHERE_BEARING_DEG + 5
            return tuple(round(v, 1) for v in info["drone"]), side, distance
        finally:
            env.close()

    first, again, other = start(3), start(3), start(8)
    assert first == again
    assert other[0] != first[0]
    with pytest.raises(ValueError, match="unknown approach"):
        TrackingEnv(EnvConfig(scenario="car-turns", approach="above"))


def test_the_environment_vectorises_with_gymnasium():
    """Users' own trainers (Stable-Baselines3, CleanRL) step it through Gymnasium's vector API."""
    import gymnasium as gym
    import numpy as np

    from skytrack.training.env import EnvConfig, TrackingEnv

    def make():
        return TrackingEnv(
            EnvConfig(scenario="car-straight", tracker="kcf", episode_s=0.5, image_scale=0.5, setup="hot")
        )

    envs = gym.vector.SyncVectorEnv([make, make], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    try:
        obs, _ = envs.reset(seed=[0, 1])
        assert obs.shape == (2, ObservationBuilder.SIZE)
        ended = np.zeros(2, bool)
        for _ in range(20):  # 0.5 s episodes: both truncate and reset within these steps
            obs, rewards, terminated, truncated, infos = envs.step(np.array([FlightAction.HOLD] * 2))
            ended |= truncated
            assert np.all(np.abs(rewards) <= 1.0)
        assert ended.all()
    finally:
        envs.close()


@pytest.mark.parametrize("policy", ["random"])
def test_evaluation_only_policies_are_refused_for_a_live_vehicle(policy, tmp_path):
    from skytrack.agent.config import AgentConfig
    from skytrack.agent.live import LiveAgent

    with pytest.raises(ValueError, match="evaluation only"):
        LiveAgent(AgentConfig(policy=policy))
    r = CliRunner().invoke(app, ["demo", "--policy", policy, "--run-dir", str(tmp_path / "demo")])
    assert r.exit_code == 2 and "evaluation only" in r.output, r.output
    assert not (tmp_path / "demo").exists()  # refused before its run folder was made


def test_demo_refuses_bad_arguments_before_it_starts(tmp_path):
    for args, said in (
        (["--flight", "loop"], "unknown flight"),
        (["--policy", "bogus"], "unknown policy"),
        (["--tracker", "bogus"], "unknown tracker"),
    ):
        r = CliRunner().invoke(app, ["demo", *args, "--run-dir", str(tmp_path / "demo")])
        assert r.exit_code == 2 and said in r.output, r.output
        assert not (tmp_path / "demo").exists()
