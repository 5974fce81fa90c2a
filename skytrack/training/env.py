"""A Gymnasium environment over the in-process SITL in lockstep: the flight agent's training ground.

Each step is one camera frame (30 Hz of sim time): the action changes the
body-frame velocity the agent streams through the autopilot's offboard
interface (the same `set_offboard_setpoint` that MAVLink's
SET_POSITION_TARGET_LOCAL_NED reaches), the simulation runs until the next
frame, the tracking unit updates its box, and the observation is built from
that box and telemetry only. Ground truth is used for the reward and the
episode's end, never in the observation.

Reset flies the setup a pilot would: take off, fly behind the scenario's
primary target (the targets wait meanwhile) and select it, which initialises
the tracker on its box. Training starts "hot" instead (EnvConfig.setup): in
the air at that point, armed and holding, the state the flown set-up ends in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from skytrack.agent.flight import (
    N_FLIGHT_ACTIONS,
    OBS_LIMIT,
    FlightAction,
    ObservationBuilder,
    RewardConfig,
    Telemetry,
    VelocityCommand,
    expert_action,
    minus,
    residual_offset,
    reward,
    with_offset,
)
from skytrack.agent.ground_plane import CameraView
from skytrack.agent.interfaces import Tracker
from skytrack.agent.trackers import make_tracker
from skytrack.service.autopilot import OffboardFrame, OffboardSetpoint
from skytrack.service.config import SitlConfig
from skytrack.service.modes import FlightMode
from skytrack.service.sitl import Sitl
from skytrack.sim.config import VehicleConfig
from skytrack.sim.geometry import wrap_pi
from skytrack.sim.scenario import Scenario, load_scenario
from skytrack.sim.world import TargetState, World

STANDOFF_PITCH_DEG = -60.0
EXPERTS = {
    "pid": "the PID visual servo, seeing only what the agent sees",
    "follow": "a privileged teacher (simulation only): flies to the standoff behind the true target with its "
    "true "
    "velocity as feed-forward, so it keeps following through occlusions",
}
BASES = {
    "pid": "the PID visual servo: the agent's actions step an offset added to its command (residual policy)",
}
SETUPS = {
    "fly": "arm on the ground below the set-up point, take off and fly there (what a pilot does; ~10 s of "
    "sim time)",
    "hot": "start in the air at the set-up point, armed and holding, and settle for 2 s (training resets: "
    "the state "
    "the flown set-up ends in, at a sixth of its cost)",
}
APPROACHES = {
    "behind": "the set-up point is the standoff behind the target, facing its way (the policy's ideal start)",
    "anywhere": "the set-up point is drawn per episode around the target, facing it: 0.8-1.4 standoffs from "
    "it, within 120 deg of behind it (where a user hovering near a target selects it: the box starts off "
    "centre, of another size and aspect)",
}
ANYWHERE_RANGE = (0.8, 1.4)  # standoffs from the target
ANYWHERE_BEARING_DEG = 120.0  # at most this far round from behind the target
ANYWHERE_ATTEMPTS = 8  # points drawn before a set-up gives up
ANYWHERE_VISIBLE = 0.5  # the target's visible fraction a drawn point must give (the demo's operator's too)
# 1/s from standoff position error to velocity; higher gains turn too hard for one 0.25 m/s action a frame
FOLLOW_KP = 0.4
FOLLOW_K_YAW = 1.5  # 1/s from bearing error to yaw rate
FOLLOW_K_ALT = 0.6  # 1/s from altitude error to climb rate (as the PID's)


def standoff_m(altitude_m: float) -> float:
    """How far behind the target the drone flies so that the gimbal, STANDOFF_PITCH_DEG down, centres it."""
    return altitude_m / math.tan(math.radians(-STANDOFF_PITCH_DEG))


@dataclass(frozen=True)
class EnvConfig:
    scenario: str | tuple[str, ...] = "car-turns"  # several: each episode draws one
    tracker: str = "kcf"
    episode_s: float = 60.0
    altitude_m: float = 25.0
    lost_timeout_s: float = 3.0
    min_visible: float = 0.2  # truth visible fraction that counts as "in view" (and in-frame one: "in frame")
    reward: RewardConfig = RewardConfig()
    image_scale: float = (
        1.0  # render (and track) at this fraction of the scenario's camera size; observations are normalised
    )
    expert: str | None = None  # info["expert_action"] (DQfD labels): what EXPERTS' demonstrator would do now
    setup: str = "fly"  # one of SETUPS: how reset gets the drone to its set-up point
    base: str | None = None  # one of BASES: the actions step an offset to its command, else the command
    approach: str = "behind"  # one of APPROACHES: where the set-up point is, relative to the target


def telemetry_of(sim: Sitl) -> Telemetry:
    s = sim.autopilot.state
    assert s is not None
    return Telemetry(s.velocity, -s.position[2], s.euler[0], s.euler[1], s.euler[2], s.rates[2])


class TrackingEnv(gym.Env):
    """Keep the primary target in view with discrete velocity changes."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, config: EnvConfig = EnvConfig(), render_mode: str | None = None) -> None:
        self.config = config
        self.render_mode = render_mode
        if config.expert is not None and config.expert not in EXPERTS:
            raise ValueError(f"unknown expert {config.expert!r}; known: {', '.join(EXPERTS)}")
        if config.base is not None and config.base not in BASES:
            raise ValueError(f"unknown base {config.base!r}; known: {', '.join(BASES)}")
        if config.setup not in SETUPS:
            raise ValueError(f"unknown setup {config.setup!r}; known: {', '.join(SETUPS)}")
        if config.approach not in APPROACHES:
            raise ValueError(f"unknown approach {config.approach!r}; known: {', '.join(APPROACHES)}")
        names = (config.scenario,) if isinstance(config.scenario, str) else tuple(config.scenario)
        self.scenarios: list[Scenario] = []
        for name in names:
            base = load_scenario(name)
            if base.primary_target is None:
                raise ValueError(f"scenario {base.name} names no primary_target to track")
            if config.image_scale != 1.0:
                cam = base.camera
                base = base.model_copy(
                    update={
                        "camera": cam.model_copy(
                            update={
                                "width": int(round(cam.width * config.image_scale)),
                                "height": int(round(cam.height * config.image_scale)),
                            }
                        )
                    }
                )
            self.scenarios.append(base)
        sizes = {(s.camera.width, s.camera.height) for s in self.scenarios}
        if len(sizes) > 1:
            raise ValueError(f"scenarios {', '.join(names)} have different camera sizes {sorted(sizes)}")
        self.base_scenario: Scenario = self.scenarios[0]
        cam = self.base_scenario.camera
        self.width, self.height = cam.width, cam.height
        self.observation_space = gym.spaces.Box(-OBS_LIMIT, OBS_LIMIT, (ObservationBuilder.SIZE,), np.float32)
        self.action_space = gym.spaces.Discrete(N_FLIGHT_ACTIONS)
        self.sim: Sitl | None = None
        self.tracker: Tracker | None = None
        self._obs = ObservationBuilder(self.width, self.height)
        self.command = VelocityCommand()

    # ------------------------------------------------------------------ set-up

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # the scenario's seed makes the city (built once per process); the episode's
        # seed varies the targets' choices, gusts and sensor noise
        episode_seed = int(self.np_random.integers(0, 2**31 - 1)) if seed is None else seed
        if len(self.scenarios) > 1:  # one environment cycles through several scenarios, drawn per episode
            self.base_scenario = self.scenarios[int(self.np_random.integers(len(self.scenarios)))]
        scenario = self.base_scenario
        # start below the set-up position (EnvConfig.approach), on the ground so that the set-up flight is the
        # climb only, or there in the air ("hot"); the SITL builds the same world from the same seed
        target = next(
            t
            for t in World(scenario, episode_seed=episode_seed).target_states()
            if t.id == scenario.primary_target
        )
        # "anywhere" draws again where a building or a tree hides the target from the drawn point (a user
        # would move until they saw it); "behind" has one point
        behind = self.config.approach == "behind"
        for _ in range(1 if behind else ANYWHERE_ATTEMPTS):
            frame, truth = self._set_up(scenario, episode_seed, target)
            if truth is not None and (behind or truth.visible_fraction >= ANYWHERE_VISIBLE):
                break
        else:
            raise RuntimeError(f"{scenario.name} seed {episode_seed}: the target is not in view after set-up")
        self.tracker = make_tracker(self.config.tracker)
        self.tracker.see_camera(self._view(frame))
        self.tracker.init(frame.image, truth.box)
        self.box, self.confidence = truth.box, 1.0
        self.command = VelocityCommand()
        self._stream()
        self.sim.world_paused = False
        self._obs.reset()
        self.offset = VelocityCommand()  # a residual policy's own part (EnvConfig.base)
        if self.config.base == "pid":
            from skytrack.agent.policies import PidVisualServo

            self._base = PidVisualServo(self.width, self.height, self.config.altitude_m)  # fresh each episode
        self._base_act()
        if self.config.expert == "pid":
            from skytrack.agent.policies import PidVisualServo

            self._expert = PidVisualServo(
                self.width, self.height, self.config.altitude_m
            )  # fresh for each episode
        self.t0 = self.sim.time_s
        self.last_in_view = self.sim.time_s
        self.lost_since: float | None = None
        self.frame = frame
        info = self._info(truth)
        self._label(info)
        return self._obs(self.box, self.confidence, telemetry_of(self.sim), self._steered()), info

    def _base_act(self) -> None:
        """With a base controller: its command for the frame just seen (it keeps its own state, so once a
        frame, before the action that adds to it)."""
        if self.config.base is None:
            return
        self._base_command = self._base.act(self.box, self.confidence, telemetry_of(self.sim))

    def _steered(self) -> VelocityCommand:
        """What the agent's actions step: the residual offset with a base controller, else the command."""
        return self.command if self.config.base is None else self.offset

    def _label(self, info: dict) -> None:
        """The demonstrator's action for the observation about to be returned."""
        if self.config.expert == "pid":
            wanted = self._expert.act(self.box, self.confidence, telemetry_of(self.sim))
        elif self.config.expert == "follow":
            wanted = self.follow_command()
        else:
            return
        if self.config.base is None:
            info["expert_action"] = expert_action(self.command, wanted)
        elif self.box is None:  # the target lost: the offset is zero whatever the action (residual_offset)
            info["expert_action"] = int(FlightAction.HOLD)
        else:  # the offset that would turn the base's command into the demonstrator's
            info["expert_action"] = expert_action(self.offset, minus(wanted, self._base_command))

    def follow_command(self) -> VelocityCommand:
        """The privileged teacher's body-frame velocity: the true target's velocity plus FOLLOW_KP times the
        error to the standoff behind it (on the line from the drone, as the oracle's Follow-Me), yaw
        towards it,
        altitude held. It knows where the target is when the camera does not, so its labels teach coasting
        through an occlusion; the student that learns from them still sees only the box and telemetry."""
        t = self.primary()
        s = self.sim.vehicle.state()
        tel = telemetry_of(self.sim)
        north, east, bearing = self.standoff()
        vn = t.speed * math.cos(t.yaw) + FOLLOW_KP * (north - s.position[0])
        ve = t.speed * math.sin(t.yaw) + FOLLOW_KP * (east - s.position[1])
        c, si = math.cos(tel.yaw), math.sin(tel.yaw)
        heading_error = wrap_pi(bearing - tel.yaw)
        return VelocityCommand(
            c * vn + si * ve,
            -si * vn + c * ve,
            FOLLOW_K_ALT * (tel.altitude_m - self.config.altitude_m),
            FOLLOW_K_YAW * heading_error,
        )

    def primary(self) -> TargetState:
        """The scenario's primary target as it is now: the truth (set-up, the episode's end,
        privileged teachers)."""
        return next(t for t in self.sim.world.target_states() if t.id == self.sim.scenario.primary_target)

    def standoff(self) -> tuple[float, float, float]:
        """Where a follower of the true target wants the drone: north and east of the point standoff_m behind
        it on the line from the drone, and that line's bearing (the oracle's Follow-Me, the follow
        teacher)."""
        t = self.primary()
        s = self.sim.vehicle.state()
        ahead = standoff_m(self.config.altitude_m)
        bearing = math.atan2(t.east - s.position[1], t.north - s.position[0])
        return t.north - ahead * math.cos(bearing), t.east - ahead * math.sin(bearing), bearing

    def _set_up(self, scenario: Scenario, episode_seed: int, target: TargetState):
        """A fresh SITL flown to a set-up point (drawn by `_set_up_point`): the first frame and the target's
        truth in it (None where it is out of view)."""
        if self.sim is not None:
            self.sim.close()
        north, east, heading = self._set_up_point(target)
        vehicle = VehicleConfig(
            start_north_m=north,
            start_east_m=east,
            home_heading_deg=math.degrees(heading),
            start_altitude_m=self.config.altitude_m if self.config.setup == "hot" else 0.0,
        )
        self.sim = Sitl(
            SitlConfig(params_file=None, seed=episode_seed, vehicle=vehicle),
            with_mavlink=False,
            with_zenoh=False,
            scenario=scenario,
        )
        self.sim.camera_paused = True  # nothing looks at the set-up flight
        self._fly_to_start(north, east, heading)
        self.sim.camera_paused = False
        frame = self.sim.capture()
        truth = self._truth(frame)
        return frame, truth if truth is not None and truth.box is not None else None

    def _set_up_point(self, target: TargetState) -> tuple[float, float, float]:
        """North, east and heading of the point the set-up flies to and selects the target from
        (EnvConfig.approach); "anywhere" draws it from the episode's generator."""
        ahead = standoff_m(self.config.altitude_m)
        if self.config.approach == "behind":
            return (
                target.north - ahead * math.cos(target.yaw),
                target.east - ahead * math.sin(target.yaw),
                target.yaw,
            )
        distance = ahead * float(self.np_random.uniform(*ANYWHERE_RANGE))
        side = math.radians(float(self.np_random.uniform(-ANYWHERE_BEARING_DEG, ANYWHERE_BEARING_DEG)))
        bearing = target.yaw + side  # from the drone to the target
        return (
            target.north - distance * math.cos(bearing),
            target.east - distance * math.sin(bearing),
            bearing,
        )

    def _fly_to_start(self, north: float, east: float, heading: float) -> None:
        """Take off if the set-up flies, then hold the set-up point at the altitude, facing `heading`."""
        sim = self.sim
        ap = sim.autopilot
        sim.world_paused = True
        sim.gimbal.set_target(math.radians(STANDOFF_PITCH_DEG), 0.0)
        if self.config.setup == "fly":
            ap.params.set("MIS_TAKEOFF_ALT", self.config.altitude_m)
            climb = ap.params["MPC_TKO_SPEED"]
            # nobody watches the set-up: climb at the ascent limit (MPC_Z_VEL_MAX_UP, 3 m/s), not the 1.5 m/s
            # take-off rate
            ap.params.set("MPC_TKO_SPEED", min(ap.params["MPC_Z_VEL_MAX_UP"], 5.0))
            ap.arm()
            ap.takeoff()
            for _ in range(int(30 * sim.clock.rate_hz)):
                sim.step()
                if ap.mode is FlightMode.HOLD:
                    break
            ap.params.set("MPC_TKO_SPEED", climb)
        # a hot start sinks ~0.2 m as its motors spin up and is level and still again after ~2 s
        settle_steps = int((1.0 if self.config.setup == "fly" else 2.0) * sim.clock.rate_hz)
        goal = (north, east, -self.config.altitude_m)
        sp = OffboardSetpoint(OffboardFrame.LOCAL_NED, position=goal, yaw=heading)
        ap.set_offboard_setpoint(sp)
        ap.set_mode(FlightMode.OFFBOARD)
        for i in range(int(60 * sim.clock.rate_hz)):
            if i % 25 == 0:
                ap.set_offboard_setpoint(sp)
            sim.step()
            s = sim.vehicle.state()
            if math.dist(s.position, goal) < 0.5 and math.hypot(*s.velocity[:2]) < 0.3 and i > settle_steps:
                break

    # ------------------------------------------------------------------ the loop

    def _stream(self, setpoint: OffboardSetpoint | None = None) -> None:
        c = self.command
        self.sim.autopilot.set_offboard_setpoint(
            setpoint
            or OffboardSetpoint(
                OffboardFrame.BODY_NED, velocity=(c.forward, c.right, c.down), yaw_rate=c.yaw_rate
            )
        )

    def _truth(self, frame):
        return next((t for t in frame.truths if t.id == self.sim.scenario.primary_target), None)

    def _view(self, frame) -> CameraView | None:
        """The camera's view of `frame`, as its Zenoh header gives it to the live agent."""
        k, pose = self.sim.renderer.k, frame.pose
        return CameraView.of(k.fx, k.fy, k.cx, k.cy, pose.position, pose.rotation)

    def advance(self, command: VelocityCommand | OffboardSetpoint):
        """Fly `command` until the next camera frame; returns (frame, truth). Used by step and by baselines.

        A VelocityCommand is what the agent streams; an OffboardSetpoint lets the
        oracle baseline fly positions as PX4's Follow-Me would.
        """
        if isinstance(command, VelocityCommand):
            self.command = command
            self._stream()
        else:
            self._stream(command)
        sim = self.sim
        last = sim.frame.time_us if sim.frame else -1
        for _ in range(int(sim.clock.rate_hz)):
            sim.step()
            if sim.frame is not None and sim.frame.time_us != last:
                break
        frame = sim.frame
        self.tracker.see_camera(self._view(frame))
        box, conf = self.tracker.update(frame.image)
        self.box, self.confidence = (box if conf > 0 else None), conf
        self.frame = frame
        return frame, self._truth(frame)

    def step(self, action: int):
        if self.config.base is None:
            command = self.command.apply(int(action))
        else:
            self.offset = residual_offset(self.offset, int(action), tracking=self.box is not None)
            command = with_offset(self._base_command, self.offset)
        frame, truth = self.advance(command)
        return self.outcome(truth)

    def outcome(self, truth):
        """(observation, reward, terminated, truncated, info) for the frame just flown to."""
        sim, cfg = self.sim, self.config
        visible = truth is not None and truth.box is not None and truth.visible_fraction >= cfg.min_visible
        now = sim.time_s
        if visible:
            self.lost_since = None
        elif self.lost_since is None:
            self.lost_since = now
        r = reward(truth.box if visible else None, self.width, self.height, cfg.reward)
        s = sim.vehicle.state()
        crashed = (not sim.autopilot.armed) or -s.position[2] < 1.0
        fenced = sim.autopilot.fence_breached
        lost = self.lost_since is not None and now - self.lost_since > cfg.lost_timeout_s
        terminated = crashed or fenced or lost
        truncated = now - self.t0 >= cfg.episode_s
        self._base_act()
        obs = self._obs(self.box, self.confidence, telemetry_of(sim), self._steered())
        info = self._info(truth)
        in_frame = truth is not None and truth.in_frame_fraction >= cfg.min_visible
        info.update(crashed=crashed, geofence_breach=fenced, lost=lost, in_view=visible, in_frame=in_frame)
        self._label(info)
        return obs, r, terminated, truncated, info

    def _info(self, truth) -> dict:
        s = self.sim.vehicle.state()
        target = self.primary()
        return {
            "time_s": self.sim.time_s - getattr(self, "t0", self.sim.time_s),
            "truth_box": truth.box if truth else None,
            "visible_fraction": truth.visible_fraction if truth else 0.0,
            "drone": (s.position[0], s.position[1], -s.position[2]),
            "target": (target.north, target.east),
        }

    def render(self):
        return None if self.frame is None else self.frame.image[..., ::-1].copy()

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None
