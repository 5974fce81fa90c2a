"""The SITL: vehicle, autopilot and MAVLink endpoint on one simulated clock.

`Sitl.step(n)` advances in lockstep (tests, training, benchmarks); `Sitl.run()`
paces the same steps against the wall clock with a speed factor and services
MAVLink in between. One thread does it all, so a run is deterministic for a
seed whatever the machine's load, given the same inputs at the same steps.
"""

from __future__ import annotations

import logging
import signal
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from skytrack.service.autopilot import Autopilot
from skytrack.service.config import SitlConfig
from skytrack.service.endpoint import MavlinkEndpoint
from skytrack.service.params import ParamStore
from skytrack.sim.camera import CameraPose, Gimbal, Renderer, TargetTruth
from skytrack.sim.clock import SimClock
from skytrack.sim.faults import FrameFailure
from skytrack.sim.scenario import Scenario, load_scenario
from skytrack.sim.vehicle import Multicopter
from skytrack.sim.video import VideoStreamer, VideoTarget
from skytrack.sim.world import World

log = logging.getLogger("skytrack.sitl")
MAX_CATCHUP_STEPS = 50  # if the host stalls, slow down rather than lurch


@dataclass(slots=True)
class CameraFrame:
    time_us: int
    image: np.ndarray  # BGR, height x width x 3
    pose: CameraPose
    truths: list[TargetTruth]


class Sitl:
    def __init__(
        self,
        config: SitlConfig,
        *,
        with_mavlink: bool = True,
        with_zenoh: bool | None = None,
        tlog_path: Path | None = None,
        scenario: Scenario | None = None,
    ) -> None:
        self.config = config
        self.clock = SimClock(config.vehicle.physics_rate_hz)
        self.scenario = scenario or load_scenario(config.scenario)
        vehicle_cfg = config.vehicle
        # The scenario sets the weather and sensor noise unless the configuration did.
        updates = {}
        if "wind" not in vehicle_cfg.model_fields_set:
            updates["wind"] = self.scenario.wind
        if "noise" not in vehicle_cfg.model_fields_set:
            updates["noise"] = self.scenario.noise
        vehicle_cfg = vehicle_cfg.model_copy(update=updates)
        self.vehicle = Multicopter(vehicle_cfg, seed=config.seed)
        self.world = World(self.scenario, episode_seed=config.seed)
        self._world_every = int(round(config.vehicle.physics_rate_hz / config.world_rate_hz))
        self.gimbal = Gimbal(self.scenario.camera)
        self.renderer: Renderer | None = None
        self.publisher = None
        self.frame: CameraFrame | None = None
        self._frame_period_us = int(round(1e6 / self.scenario.camera.rate_hz))
        self._next_frame_us = 0
        if config.camera:
            self.renderer = Renderer(
                self.world.city, self.scenario.lighting, self.scenario.camera, self.scenario.seed
            )
            if with_zenoh is None:
                with_zenoh = with_mavlink
            if with_zenoh:
                from skytrack.sim.publisher import FramePublisher

                self.publisher = FramePublisher(
                    config.zenoh,
                    self.renderer.k,
                    self.scenario.camera.rate_hz,
                    config.vehicle_name,
                    jpeg_quality=self.scenario.camera.jpeg_quality,
                )
        camera = self.scenario.camera
        self.frame_failure = FrameFailure(self.vehicle.faults, camera.rate_hz, self.scenario.seed)
        self.video: VideoStreamer | None = None
        if config.video and self.renderer is not None and with_mavlink:
            self.video = VideoStreamer(VideoTarget.parse(config.video_target), self.scenario.camera.rate_hz)
        self.params = ParamStore(config.params_file, reset=config.reset_params)
        if self.params.recovered:
            log.warning(
                "%s could not be read: started from %s",
                config.params_file,
                "its backup" if self.params.recovered == "backup" else "the defaults",
            )
        if config.mavlink.system_id is not None:  # given (a flag, -i N): saved, as PX4's rcS sets it
            self.params.set("MAV_SYS_ID", config.mavlink.system_id)
        self.system_id = self.params.get_int("MAV_SYS_ID")
        self.autopilot = Autopilot(
            self.params, config.autopilot_rate_hz, self.vehicle.frame, faults=self.vehicle.faults
        )
        if vehicle_cfg.start_altitude_m == 0.0:  # home is where it stands at boot (an instance's spawn point)
            self.autopilot.home_ned = (vehicle_cfg.start_north_m, vehicle_cfg.start_east_m, 0.0)
        self._ap_every = int(round(config.vehicle.physics_rate_hz / config.autopilot_rate_hz))
        self.endpoint: MavlinkEndpoint | None = None
        self.tlog_path: Path | None = None
        if with_mavlink:
            if tlog_path is None:
                stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
                tlog_path = config.log_dir / f"flight-{stamp}.tlog"
            self.tlog_path = tlog_path
            self.endpoint = MavlinkEndpoint(
                self.autopilot,
                config.mavlink.model_copy(update={"system_id": self.system_id}),
                config.telemetry,
                tlog_path,
                config.vehicle.battery.cells,
                gimbal=self.gimbal,
                faults=self.vehicle.faults,
            )
        self.world_paused = False  # setup code (training resets) may hold the targets still
        self.camera_paused = False  # ... and skip rendering frames nobody looks at
        self._stop = False
        self._autopilot_step()  # telemetry has a state to report from the first packet on
        if vehicle_cfg.start_altitude_m > 0.0:
            self.autopilot.start_in_air()
            self._autopilot_step()

    @property
    def time_s(self) -> float:
        return self.clock.time_s

    def _autopilot_step(self) -> None:
        if self.vehicle.crashed and not self.autopilot.crashed:
            self.autopilot.report_crash(self.vehicle.crash_reason)
        esc = self.autopilot.update(self.clock.time_us, self.vehicle.estimate())
        self.vehicle.set_esc(esc)

    def step(self, n: int = 1) -> None:
        """Advance n physics steps, running autopilot, world, camera and MAVLink at their own rates."""
        for _ in range(n):
            self.vehicle.step()
            self.clock.advance()
            steps = self.clock.steps
            if steps % self._world_every == 0:
                dt = self._world_every * self.clock.dt
                if not self.world_paused:
                    if not self.autopilot.landed:
                        self.world.vehicle_took_off()
                    self.world.step(dt)
                self.gimbal.step(dt, self.autopilot.state.euler[2] if self.autopilot.state else 0.0)
            if steps % self._ap_every == 0:
                self._autopilot_step()
                if self.renderer is not None and self.clock.time_us >= self._next_frame_us:
                    self._next_frame_us += self._frame_period_us
                    if not self.camera_paused:
                        self.capture()
                if self.endpoint is not None:
                    self.endpoint.poll(0.0)
                    self.endpoint.service(self.clock.time_us)

    def capture(self) -> CameraFrame:
        """Render the camera now (and publish it, when publishing)."""
        assert self.renderer is not None, "the camera is disabled in this configuration"
        s = self.vehicle.state()
        # local down is zero at the resting centre of gravity; the city's ground is zero
        n, e, d = s.position
        pose = self.gimbal.pose((n, e, d - self.vehicle.rest_height_m), s.euler[2])
        image, truths = self.renderer.render(pose, self.world.target_states())
        self.frame = CameraFrame(self.clock.time_us, image, pose, truths)
        sent = self.frame_failure.apply(self.frame)  # an injected camera failure (sim/faults.py)
        if sent is not None:
            if self.publisher is not None:
                self.publisher.publish(sent.time_us, sent.image, sent.pose, sent.truths)
            if self.video is not None:
                self.video.push(sent.image)
        return self.frame

    def stop(self) -> None:
        self._stop = True

    def run(self, duration_s: float | None = None) -> None:
        """Fly in real time (times `speed`) until stopped, a signal arrives, or duration_s of sim time."""
        previous = {
            sig: signal.signal(sig, lambda *_: self.stop()) for sig in (signal.SIGINT, signal.SIGTERM)
        }
        try:
            self._run(duration_s)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.close()

    def _run(self, duration_s: float | None) -> None:
        speed = self.config.speed
        dt = self.clock.dt
        start_wall = time.monotonic()
        start_steps = self.clock.steps
        end_steps = None if duration_s is None else start_steps + int(round(duration_s / dt))
        while not self._stop and (end_steps is None or self.clock.steps < end_steps):
            due = start_steps + int((time.monotonic() - start_wall) * speed / dt)
            behind = due - self.clock.steps
            if behind > MAX_CATCHUP_STEPS:
                # Shift the schedule instead of running a burst: sim time stays smooth.
                start_wall += (behind - MAX_CATCHUP_STEPS) * dt / speed
                behind = MAX_CATCHUP_STEPS
            if behind > 0:
                self.step(behind)
                continue
            wait = (self.clock.steps + 1 - start_steps) * dt / speed - (time.monotonic() - start_wall)
            if self.endpoint is not None:
                self.endpoint.poll(max(0.0, wait))
            elif wait > 0:
                time.sleep(wait)

    def close(self) -> None:
        self.params.close()
        if self.video is not None:
            self.video.close()
            self.video = None
        if self.endpoint is not None:
            self.endpoint.close()
            self.endpoint = None
        if self.publisher is not None:
            self.publisher.close()
            self.publisher = None
