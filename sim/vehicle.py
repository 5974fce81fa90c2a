"""JSBSim's F450 quadcopter as a steppable vehicle.

The model is the one shipped in the `jsbsim` package (aircraft/F450: 1.4 kg,
four DJI E305 motors with 9450 propellers, ground contacts). We drive it only
through its four ESC inputs (`fcs/cmd??_ext_nd`, 0..1) with JSBSim's own
stability augmentation switched off, so the autopilot in `service` closes
every loop itself. Motor order is PX4's quad-X: front-right, rear-left,
front-left, rear-right.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import jsbsim
import numpy as np

from skytrack.sim.config import VehicleConfig
from skytrack.sim.environment import HP_TO_W, Battery, Wind
from skytrack.sim.faults import Faults
from skytrack.sim.geometry import LocalFrame, Quat, quat_from_euler, wrap_pi

FT = 0.3048
ESC_PROPERTIES = ("fcs/cmdFR_ext_nd", "fcs/cmdAL_ext_nd", "fcs/cmdFL_ext_nd", "fcs/cmdAR_ext_nd")
MOTOR_COUNT = 4
SETTLE_STEPS = 250  # let the gear springs settle before time zero


@dataclass(slots=True)
class VehicleState:
    """Where the vehicle is and how it moves, in the local NED frame at home."""

    time_us: int
    position: tuple[float, float, float]  # m, NED from home
    velocity: tuple[float, float, float]  # m/s, NED
    attitude: Quat  # body -> NED
    euler: tuple[float, float, float]  # roll, pitch, yaw, rad
    rates: tuple[float, float, float]  # body p, q, r, rad/s
    lat_deg: float
    lon_deg: float
    alt_m: float  # MSL
    on_ground: bool
    battery_voltage_v: float
    battery_current_a: float
    battery_charge: float  # 0..1
    battery_consumed_mah: float


class _Silenced:
    """JSBSim prints model-loading chatter on the C stdout; keep the terminal clean."""

    def __enter__(self) -> None:
        self._saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)

    def __exit__(self, *exc: object) -> None:
        os.dup2(self._saved, 1)
        os.close(self._saved)


CRASH_SPEED_MPS = 6.0  # touching the ground faster than this breaks the airframe
MAX_RATE_RPS = 60.0  # body rates beyond this (or a state that is not finite): the physics have diverged
MAX_SPEED_MPS = 150.0


class Multicopter:
    """The F450 in JSBSim with wind, battery and a noisy state estimate.

    A hard impact (ground contact faster than CRASH_SPEED_MPS) or physics that diverge leave a wreck: the
    vehicle lies still on the ground where it hit, `crashed` says so, and JSBSim is no longer stepped, so
    that no NaN or absurd value ever reaches the autopilot or the telemetry."""

    def __init__(self, config: VehicleConfig, seed: int = 0) -> None:
        self.config = config
        self.dt = 1.0 / config.physics_rate_hz
        self.frame = LocalFrame(config.home_lat_deg, config.home_lon_deg, config.home_alt_m)
        self._rng = np.random.default_rng(seed)
        self._noise_rng = np.random.default_rng([seed, 1])
        self.wind = Wind(config.wind, self._rng, self.dt)
        self.battery = Battery(config.battery)
        self.faults = Faults()  # injected failures (MAV_CMD_INJECT_FAILURE), honoured here

        with _Silenced():
            fdm = jsbsim.FGFDMExec(None)
            fdm.set_debug_level(0)
            if not fdm.load_model("F450"):
                raise RuntimeError("JSBSim could not load its F450 model")
        fdm.set_dt(self.dt)
        fdm["simulation/randomseed"] = seed
        start_lat, start_lon, _ = self.frame.to_global(config.start_north_m, config.start_east_m, 0.0)
        fdm["ic/lat-geod-deg"] = start_lat
        fdm["ic/long-gc-deg"] = start_lon
        fdm["ic/terrain-elevation-ft"] = config.home_alt_m / FT
        fdm["ic/h-agl-ft"] = 0.5
        fdm["ic/psi-true-deg"] = config.home_heading_deg
        with _Silenced():
            fdm.run_ic()
        self.fdm = fdm
        pm = fdm.get_property_manager()
        node = pm.get_node
        self._esc = [node(p) for p in ESC_PROPERTIES]
        self._wind_nodes = [
            node("atmosphere/wind-north-fps"),
            node("atmosphere/wind-east-fps"),
            node("atmosphere/wind-down-fps"),
        ]
        self._power = [node(f"propulsion/engine[{i}]/power-hp") for i in range(MOTOR_COUNT)]
        self._n = {
            name: node(path)
            for name, path in {
                "lat": "position/lat-geod-deg",
                "lon": "position/long-gc-deg",
                "agl": "position/h-agl-ft",
                "vn": "velocities/v-north-fps",
                "ve": "velocities/v-east-fps",
                "vd": "velocities/v-down-fps",
                "phi": "attitude/phi-rad",
                "theta": "attitude/theta-rad",
                "psi": "attitude/psi-rad",
                "p": "velocities/p-rad_sec",
                "q": "velocities/q-rad_sec",
                "r": "velocities/r-rad_sec",
                "wow0": "gear/unit[0]/WOW",
                "wow1": "gear/unit[1]/WOW",
                "wow2": "gear/unit[2]/WOW",
            }.items()
        }
        self.esc = [0.0] * MOTOR_COUNT
        self.steps = 0
        self.wreck: VehicleState | None = None
        self.crash_reason = ""
        self._last_fix = (config.home_lat_deg, config.home_lon_deg, 0.0)  # lat, lon, yaw: the last good ones
        for _ in range(SETTLE_STEPS):
            fdm.run()
        self._rest_agl_m = self._n["agl"].get_double_value() * FT
        if config.start_altitude_m > 0.0:
            # the same vehicle lifted to the start height, at rest: its motors spin up within ~0.2 s once
            # the autopilot commands them, sinking it ~0.15 m (the autopilot starts armed and holding)
            fdm["ic/h-agl-ft"] = (self._rest_agl_m + config.start_altitude_m) / FT
            with _Silenced():
                fdm.reset_to_initial_conditions(0)

    @property
    def rest_height_m(self) -> float:
        """Height of the centre of gravity above the ground when the vehicle stands on its gear."""
        return self._rest_agl_m

    @property
    def time_us(self) -> int:
        return self.steps * int(round(self.dt * 1e6))

    def set_esc(self, commands: list[float]) -> None:
        """Set the four ESC inputs, each clipped to 0..1 (NaN counts as 0); a motor failed off stays at 0."""
        off = self.faults.motors_off
        for i, node in enumerate(self._esc):
            u = commands[i]
            u = 0.0 if not (u > 0.0) or off >> i & 1 else (1.0 if u > 1.0 else u)
            self.esc[i] = u
            node.set_double_value(u)

    @property
    def crashed(self) -> bool:
        return self.wreck is not None

    def step(self) -> None:
        if self.wreck is not None:
            self.steps += 1  # time goes on; the wreck lies still
            return
        wn, we, wd = self.wind.step()
        nodes = self._wind_nodes
        nodes[0].set_double_value(wn / FT)
        nodes[1].set_double_value(we / FT)
        nodes[2].set_double_value(wd / FT)
        if not self.fdm.run():
            raise RuntimeError("JSBSim stopped integrating")
        shaft_w = sum(p.get_double_value() for p in self._power) * HP_TO_W
        self.battery.step(shaft_w if math.isfinite(shaft_w) else 0.0, self.dt)
        self.steps += 1
        self._check_integrity()

    def _check_integrity(self) -> None:
        n = self._n
        vn, ve, vd = (n[k].get_double_value() * FT for k in ("vn", "ve", "vd"))
        rates = [n[k].get_double_value() for k in ("p", "q", "r")]
        values = (vn, ve, vd, *rates)
        if not all(math.isfinite(v) for v in values):
            return self._wrecked("the physics diverged (non-finite state)")
        if (
            max(abs(r) for r in rates) > MAX_RATE_RPS
            or math.sqrt(vn * vn + ve * ve + vd * vd) > MAX_SPEED_MPS
        ):
            return self._wrecked("the physics diverged (absurd rates or speed)")
        on_ground = (
            n["wow0"].get_double_value() or n["wow1"].get_double_value() or n["wow2"].get_double_value()
        )
        if on_ground and vd > CRASH_SPEED_MPS:
            return self._wrecked(f"ground impact at {vd:.1f} m/s")
        if self.steps % 25 == 0:
            lat, lon, yaw = (n[k].get_double_value() for k in ("lat", "lon", "psi"))
            if math.isfinite(lat) and math.isfinite(lon) and math.isfinite(yaw):
                self._last_fix = (lat, lon, wrap_pi(yaw))

    def _wrecked(self, reason: str) -> None:
        lat, lon, yaw = self._last_fix
        lat_now, lon_now = self._n["lat"].get_double_value(), self._n["lon"].get_double_value()
        if math.isfinite(lat_now) and math.isfinite(lon_now):
            lat, lon = lat_now, lon_now
        alt = self.config.home_alt_m
        north, east, down = self.frame.to_ned(lat, lon, alt)
        b = self.battery
        self.wreck = VehicleState(
            time_us=self.time_us,
            position=(north, east, down),
            velocity=(0.0, 0.0, 0.0),
            attitude=quat_from_euler(0.0, 0.0, yaw),
            euler=(0.0, 0.0, yaw),
            rates=(0.0, 0.0, 0.0),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            on_ground=True,
            battery_voltage_v=b.voltage_v,
            battery_current_a=0.0,
            battery_charge=b.charge,
            battery_consumed_mah=b.consumed_mah,
        )
        self.crash_reason = reason

    def state(self) -> VehicleState:
        """The true state, read from JSBSim (the wreck's, once it has crashed)."""
        if self.wreck is not None:
            self.wreck.time_us = self.time_us
            return self.wreck
        n = self._n
        lat = n["lat"].get_double_value()
        lon = n["lon"].get_double_value()
        agl = n["agl"].get_double_value() * FT
        alt = self.config.home_alt_m + agl - self._rest_agl_m
        north, east, down = self.frame.to_ned(lat, lon, alt)
        roll = n["phi"].get_double_value()
        pitch = n["theta"].get_double_value()
        yaw = wrap_pi(n["psi"].get_double_value())
        b = self.battery
        return VehicleState(
            time_us=self.time_us,
            position=(north, east, down),
            velocity=(
                n["vn"].get_double_value() * FT,
                n["ve"].get_double_value() * FT,
                n["vd"].get_double_value() * FT,
            ),
            attitude=quat_from_euler(roll, pitch, yaw),
            euler=(roll, pitch, yaw),
            rates=(n["p"].get_double_value(), n["q"].get_double_value(), n["r"].get_double_value()),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            on_ground=bool(
                n["wow0"].get_double_value() or n["wow1"].get_double_value() or n["wow2"].get_double_value()
            ),
            battery_voltage_v=b.voltage_v,
            battery_current_a=b.current_a,
            battery_charge=b.charge,
            battery_consumed_mah=b.consumed_mah,
        )

    def estimate(self) -> VehicleState:
        """The state as the autopilot's estimator would report it: truth plus sensor noise."""
        s = self.state()
        c = self.config.noise
        w = self._noise_rng.standard_normal(12).tolist()
        p, v, r = s.position, s.velocity, s.rates
        pos = (p[0] + c.position_m * w[0], p[1] + c.position_m * w[1], p[2] + c.position_m * w[2])
        roll = s.euler[0] + c.attitude_rad * w[6]
        pitch = s.euler[1] + c.attitude_rad * w[7]
        yaw = wrap_pi(s.euler[2] + c.attitude_rad * w[8])
        lat, lon, alt = self.frame.to_global(*pos)
        # built directly: dataclasses.replace costs as much as the rest of this method
        return VehicleState(
            s.time_us,
            pos,
            (v[0] + c.velocity_mps * w[3], v[1] + c.velocity_mps * w[4], v[2] + c.velocity_mps * w[5]),
            quat_from_euler(roll, pitch, yaw),
            (roll, pitch, yaw),
            (r[0] + c.gyro_rps * w[9], r[1] + c.gyro_rps * w[10], r[2] + c.gyro_rps * w[11]),
            lat,
            lon,
            alt,
            s.on_ground,
            *self._battery_reading(s),
        )

    def _battery_reading(self, s: VehicleState) -> tuple[float, float, float, float]:
        """Voltage, current, charge and consumption as the battery monitor reads them (empty once failed)."""
        if self.faults.battery_empty:
            cells = self.config.battery.cells
            return cells * Battery.CELL_EMPTY_V, s.battery_current_a, 0.0, s.battery_consumed_mah
        return s.battery_voltage_v, s.battery_current_a, s.battery_charge, s.battery_consumed_mah
