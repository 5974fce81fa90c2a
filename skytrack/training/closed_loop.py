"""Closed-loop evaluation: fly a policy against scenarios and seeds, and measure how well it keeps the target
in view.

Per scenario and seed: fraction of time the target is in view, mean normalised
centre error, mean box-size error against the desired box, time to first
loss, crashes and geofence breaches; and where the time went, per frame, by
what the tracker said against the truth (TRACKER_STATES): which of the
tracker or the flight lost a target, and whether the tracker knew. Drifts
(the box on something else right after a frame on the target) are counted
with how many began at one of the tracker's re-detection jumps, and its
jumps with how many landed on the target (drift_counts).
Baselines: the PID visual servo, an oracle that follows the target's true
position (as PX4's Follow-Me does) and random actions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skytrack.agent import policies
from skytrack.agent.evaluation import repeatable
from skytrack.agent.metrics import rect_iou
from skytrack.agent.policies import FLIGHT_DEFAULT_TRACKER
from skytrack.service.autopilot import OffboardFrame, OffboardSetpoint
from skytrack.training.env import EnvConfig, TrackingEnv, telemetry_of

ORACLE = "oracle"  # simulation only: it reads the target's true position
# Where a frame's time went, by the tracker's report (its box, or gone: confidence 0) against the truth:
TRACKER_STATES = (
    "tracked",  # the tracker's box on the target (it overlaps the target's visible part)
    "on_other",  # the tracker reports a box that is not on the target (in view or not): it drifted
    "missed",  # the target in view, the tracker reports it gone
    "hidden",  # the target in the frame but hidden (a tree's crown, a bridge), the tracker reports it gone
    "out_of_frame",  # the target outside the frame, the tracker reports it gone
)
POLICIES = (*policies.POLICIES, ORACLE)  # the agent's registry, and the oracle


@dataclass
class RunTrace:
    scenario: str
    seed: int
    policy: str
    times: list[float] = field(default_factory=list)
    drone: list[tuple[float, float, float]] = field(default_factory=list)
    target: list[tuple[float, float]] = field(default_factory=list)
    centre_error: list[float] = field(default_factory=list)  # NaN when not in view
    size_error: list[float] = field(default_factory=list)
    in_view: list[bool] = field(default_factory=list)
    in_frame: list[bool] = field(default_factory=list)  # in the frame, hidden or not: the camera points there
    tracker_state: list[str] = field(default_factory=list)  # one of TRACKER_STATES per frame
    jumped: list[bool] = field(default_factory=list)  # the tracker re-detected (jumped) at this frame
    crashed: bool = False
    geofence_breach: bool = False

    def metrics(self) -> dict:
        in_view = np.array(self.in_view, bool)
        ce = np.array(self.centre_error, float)
        se = np.array(self.size_error, float)
        first_loss = next((t for t, v in zip(self.times, self.in_view) if not v), None)
        return {
            "in_view_fraction": float(in_view.mean()) if len(in_view) else 0.0,
            "in_frame_fraction": float(np.mean(self.in_frame)) if self.in_frame else 0.0,
            "mean_center_error": float(np.nanmean(ce)) if np.isfinite(ce).any() else None,
            "box_size_error": float(np.nanmean(se)) if np.isfinite(se).any() else None,
            "time_to_first_loss_s": first_loss,
            "crashes": int(self.crashed),
            "geofence_breaches": int(self.geofence_breach),
            "duration_s": self.times[-1] if self.times else 0.0,
            **{
                f"time_{state}": (
                    float(np.mean([s == state for s in self.tracker_state])) if self.tracker_state else 0.0
                )
                for state in TRACKER_STATES
            },
            **drift_counts(self.tracker_state, self.jumped),
        }


COUNTS = ("drifts", "drifts_at_redetection", "redetections", "redetections_onto_target")


def drift_counts(states: list[str], jumped: list[bool]) -> dict:
    """How often the tracker drifted (a frame on something else, a look-alike or the background, right after
    one on the target), how many of those drifts began at a re-detection jump, how often it jumped and how
    many jumps landed on the target (COUNTS)."""
    jumped = list(jumped) + [False] * (len(states) - len(jumped))
    onsets = [i for i in range(1, len(states)) if states[i] == "on_other" and states[i - 1] == "tracked"]
    jumps = [i for i, j in enumerate(jumped) if j]
    return {
        "drifts": len(onsets),
        "drifts_at_redetection": sum(jumped[i] for i in onsets),
        "redetections": len(jumps),
        "redetections_onto_target": sum(states[i] == "tracked" for i in jumps),
    }


def tracker_state(box, confidence: float, truth_box, in_view: bool, in_frame: bool) -> str:
    """Which of TRACKER_STATES a frame is in: the tracker's `box` and `confidence` against the target's true
    box (its visible part; None when none of it is) and whether the target is in view and in the frame."""
    if confidence > 0 and box is not None:
        on = truth_box is not None and rect_iou(np.array([box]), np.array([truth_box]))[0] > 0
        return "tracked" if on else "on_other"
    if in_view:
        return "missed"
    return "hidden" if in_frame else "out_of_frame"


def _errors(box, env: TrackingEnv) -> tuple[float, float]:
    w, h = env.width, env.height
    x, y, bw, bh = box
    centre = math.hypot((x + bw / 2 - w / 2) / (w / 2), (y + bh / 2 - h / 2) / (h / 2)) / math.sqrt(2)
    dw, dh = env.config.reward.desired_size
    size = abs(math.sqrt(bw * bh) / math.sqrt(dw * w * dh * h) - 1.0)
    return centre, size


def oracle_setpoint(env: TrackingEnv) -> OffboardSetpoint:
    """Follow-Me: hold the standoff behind the true target, facing it (privileged: simulation only)."""
    north, east, bearing = env.standoff()
    return OffboardSetpoint(
        OffboardFrame.LOCAL_NED, position=(north, east, -env.config.altitude_m), yaw=bearing
    )


def run_episode(
    policy: str,
    scenario: str,
    seed: int,
    duration_s: float = 60.0,
    tracker: str = FLIGHT_DEFAULT_TRACKER,
    weights: Path | None = None,  # a learned policy's weights; none: its shipped ones
    approach: str = "behind",  # where the target is selected from (env.APPROACHES)
) -> RunTrace:
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; known: {', '.join(POLICIES)}")
    env = TrackingEnv(EnvConfig(scenario=scenario, tracker=tracker, episode_s=duration_s, approach=approach))
    trace = RunTrace(scenario, seed, policy)
    try:
        with repeatable():
            _fly(env, policy, seed, weights, trace)
    finally:
        env.close()
    return trace


def _fly(env: TrackingEnv, policy: str, seed: int, weights: Path | None, trace: RunTrace) -> None:
    env.reset(seed=seed)
    flyer = None
    if policy != ORACLE:
        flyer = policies.POLICIES[policy].build(
            env.width, env.height, env.config.altitude_m, seed=seed, weights=weights
        )
    redetections = getattr(env.tracker, "redetections", 0)  # (trackers that re-detect count their jumps)
    while True:
        if flyer is None:
            command = oracle_setpoint(env)
        else:
            command = flyer.act(env.box, env.confidence, telemetry_of(env.sim))
        _, truth = env.advance(command)
        _, _, terminated, truncated, info = env.outcome(truth)
        trace.times.append(info["time_s"])
        trace.drone.append(info["drone"])
        trace.target.append(info["target"])
        trace.in_view.append(bool(info["in_view"]))
        trace.in_frame.append(bool(info["in_frame"]))
        now = getattr(env.tracker, "redetections", 0)
        trace.jumped.append(now > redetections)
        redetections = now
        trace.tracker_state.append(
            tracker_state(
                env.box, env.confidence, truth and truth.box, bool(info["in_view"]), bool(info["in_frame"])
            )
        )
        if info["in_view"]:
            ce, se = _errors(truth.box, env)
        else:
            ce = se = float("nan")
        trace.centre_error.append(ce)
        trace.size_error.append(se)
        trace.crashed |= info["crashed"]
        trace.geofence_breach |= info["geofence_breach"]
        # a lost target ends a training episode, but evaluation flies on to the time limit
        if truncated or info["crashed"] or info["geofence_breach"]:
            return


def summarise(traces: list[RunTrace]) -> dict:
    runs = {f"{t.scenario}/seed{t.seed}": t.metrics() for t in traces}
    keys = (
        "in_view_fraction",
        "in_frame_fraction",
        "mean_center_error",
        "box_size_error",
        "time_to_first_loss_s",
        *(f"time_{state}" for state in TRACKER_STATES),
    )
    overall = {}
    for k in keys:
        vals = [r[k] for r in runs.values() if r[k] is not None]
        overall[k] = float(np.mean(vals)) if vals else None
    for k in COUNTS:
        overall[k] = sum(r[k] for r in runs.values())
    overall["crashes"] = sum(r["crashes"] for r in runs.values())
    overall["geofence_breaches"] = sum(r["geofence_breaches"] for r in runs.values())
    per_scenario = {}
    for sc in sorted({t.scenario for t in traces}):
        sub = [t.metrics() for t in traces if t.scenario == sc]
        per_scenario[sc] = {
            k: (
                float(np.mean([r[k] for r in sub if r[k] is not None]))
                if any(r[k] is not None for r in sub)
                else None
            )
            for k in keys
        }
        per_scenario[sc].update({k: sum(r[k] for r in sub) for k in COUNTS})
    return {"overall": overall, "per_scenario": per_scenario, "runs": runs}


def plot_traces(traces: list[RunTrace], folder) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for t in traces:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5), dpi=90)
        d = np.array(t.drone)
        g = np.array(t.target)
        ax1.plot(d[:, 1], d[:, 0], label="drone")
        ax1.plot(g[:, 1], g[:, 0], label="target")
        ax1.set_xlabel("east (m)")
        ax1.set_ylabel("north (m)")
        ax1.set_aspect("equal", adjustable="datalim")
        ax1.legend()
        ax1.set_title(f"{t.policy}: {t.scenario} seed {t.seed} (top-down)")
        ax2.plot(t.times, t.centre_error, label="normalised centre error")
        ax2.plot(t.times, t.size_error, label="box-size error")
        ax2.set_xlabel("time (s)")
        ax2.set_ylim(0, 1.5)
        ax2.legend()
        ax2.set_title(f"in view {np.mean(t.in_view):.0%}")
        fig.tight_layout()
        path = folder / f"{t.policy}_{t.scenario}_seed{t.seed}.png"
        fig.savefig(path)
        plt.close(fig)
        out.append(path)
    return out
