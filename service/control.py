"""Cascaded multicopter control, after PX4's mc_pos_control, mc_att_control and mc_rate_control.

position -> velocity -> acceleration/thrust vector -> attitude (quaternion) ->
body rates -> normalised torques -> quad-X mixer -> ESC commands. Everything
runs at the autopilot rate on plain floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from skytrack.service.params import ParamStore
from skytrack.sim.geometry import (
    Quat,
    Vec3,
    quat_between,
    quat_canonical,
    quat_conj,
    quat_dcm_z,
    quat_from_euler,
    quat_mul,
    quat_normalized,
    quat_rotate,
)
from skytrack.sim.vehicle import VehicleState

G = 9.80665
NAN = float("nan")
ESC_IDLE = 0.08  # armed motors spin at this ESC command, as PX4's idle


@dataclass(slots=True)
class TrajectorySetpoint:
    """PX4's trajectory_setpoint: NaN in an axis means 'not controlled on this level'."""

    position: Vec3 = (NAN, NAN, NAN)
    velocity: Vec3 = (NAN, NAN, NAN)
    yaw: float = NAN
    yawspeed: float = 0.0


@dataclass(slots=True)
class ControlGains:
    """Controller gains and limits, read from the parameters (PX4 units converted to SI)."""

    xy_p: float
    z_p: float
    vxy_p: float
    vxy_i: float
    vxy_d: float
    vz_p: float
    vz_i: float
    vz_d: float
    hover_thrust: float
    thr_min: float
    thr_max: float
    tilt_max: float
    xy_vel_max: float
    z_vel_up: float
    z_vel_dn: float
    att_p: Vec3
    yaw_weight: float
    rate_p: Vec3
    rate_i: Vec3
    rate_d: Vec3
    rate_max: Vec3

    @classmethod
    def from_params(cls, p: ParamStore) -> ControlGains:
        rad = math.radians
        return cls(
            xy_p=p["MPC_XY_P"],
            z_p=p["MPC_Z_P"],
            vxy_p=p["MPC_XY_VEL_P_ACC"],
            vxy_i=p["MPC_XY_VEL_I_ACC"],
            vxy_d=p["MPC_XY_VEL_D_ACC"],
            vz_p=p["MPC_Z_VEL_P_ACC"],
            vz_i=p["MPC_Z_VEL_I_ACC"],
            vz_d=p["MPC_Z_VEL_D_ACC"],
            hover_thrust=p["MPC_THR_HOVER"],
            thr_min=p["MPC_THR_MIN"],
            thr_max=p["MPC_THR_MAX"],
            tilt_max=rad(p["MPC_TILTMAX_AIR"]),
            xy_vel_max=p["MPC_XY_VEL_MAX"],
            z_vel_up=p["MPC_Z_VEL_MAX_UP"],
            z_vel_dn=p["MPC_Z_VEL_MAX_DN"],
            att_p=(p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]),
            yaw_weight=p["MC_YAW_WEIGHT"],
            rate_p=(p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]),
            rate_i=(p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]),
            rate_d=(p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], 0.0),
            rate_max=(
                rad(p["MC_ROLLRATE_MAX"]),
                rad(p["MC_PITCHRATE_MAX"]),
                rad(p["MC_YAWRATE_MAX"]),
            ),
        )


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def attitude_from_body_z(body_z: Vec3, yaw: float) -> Quat:
    """PX4's bodyzToAttitude: the attitude whose z axis is body_z, heading `yaw`."""
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    bx = (
        yc[1] * body_z[2] - yc[2] * body_z[1],
        yc[2] * body_z[0] - yc[0] * body_z[2],
        yc[0] * body_z[1] - yc[1] * body_z[0],
    )
    if body_z[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    n = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    if n < 1e-6:
        bx = (0.0, 0.0, 1.0)
    else:
        bx = (bx[0] / n, bx[1] / n, bx[2] / n)
    by = (
        body_z[1] * bx[2] - body_z[2] * bx[1],
        body_z[2] * bx[0] - body_z[0] * bx[2],
        body_z[0] * bx[1] - body_z[1] * bx[0],
    )
    # rotation matrix with columns bx, by, body_z -> quaternion
    m00, m01, m02 = bx[0], by[0], body_z[0]
    m10, m11, m12 = bx[1], by[1], body_z[1]
    m20, m21, m22 = bx[2], by[2], body_z[2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return quat_normalized(q)


def mix_quad_x(thrust: float, roll: float, pitch: float, yaw: float) -> list[float]:
    """Normalised motor thrusts (0..1) for PX4's quad-X order FR, RL, FL, RR.

    Roll and pitch have priority: when they saturate a motor the collective
    thrust gives way, and yaw gets only the authority that is left.
    """
    rp = (-roll + pitch, roll - pitch, roll + pitch, -roll - pitch)
    hi, lo = max(rp), min(rp)
    span = hi - lo
    if span > 1.0:
        scale = 1.0 / span
        rp = tuple(v * scale for v in rp)
        hi, lo = hi * scale, lo * scale
    if thrust + hi > 1.0:
        thrust = 1.0 - hi
    if thrust + lo < 0.0:
        thrust = -lo
    m = [thrust + v for v in rp]
    ysign = (1.0, 1.0, -1.0, -1.0)
    room = 1.0
    if yaw != 0.0:
        for i in range(4):
            dy = yaw * ysign[i]
            if dy > 0.0:
                room = min(room, (1.0 - m[i]) / dy)
            else:
                room = min(room, m[i] / -dy)
        room = max(0.0, room)
    y = yaw * room
    return [m[i] + y * ysign[i] for i in range(4)]


class MulticopterController:
    """Position, velocity, attitude and rate control with PX4's structure."""

    def __init__(self, gains: ControlGains, dt: float) -> None:
        self.gains = gains
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]
        self._prev_vel: Vec3 | None = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self._prev_rates: Vec3 | None = None
        self._rate_dot = [0.0, 0.0, 0.0]
        self.collective = 0.0
        self.attitude_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self.velocity_sp: Vec3 = (0.0, 0.0, 0.0)

    def velocity_setpoint(
        self, state: VehicleState, sp: TrajectorySetpoint, xy_limit: float | None = None
    ) -> Vec3:
        g = self.gains
        pos, vel = state.position, state.velocity
        out = []
        for i, p_gain in ((0, g.xy_p), (1, g.xy_p), (2, g.z_p)):
            v_ff = sp.velocity[i]
            if math.isfinite(sp.position[i]):
                v = p_gain * (sp.position[i] - pos[i]) + (v_ff if math.isfinite(v_ff) else 0.0)
            elif math.isfinite(v_ff):
                v = v_ff
            else:
                v = vel[i] if i < 2 else 0.0
            out.append(v)
        limit = g.xy_vel_max if xy_limit is None else min(xy_limit, g.xy_vel_max)
        h = math.hypot(out[0], out[1])
        if h > limit:
            out[0] *= limit / h
            out[1] *= limit / h
        out[2] = _clip(out[2], -g.z_vel_up, g.z_vel_dn)
        return (out[0], out[1], out[2])

    def update(
        self,
        state: VehicleState,
        sp: TrajectorySetpoint,
        yaw_sp: float,
        xy_limit: float | None = None,
    ) -> list[float]:
        """One control step; returns the four normalised motor thrusts."""
        g, dt = self.gains, self.dt
        vel_sp = self.velocity_setpoint(state, sp, xy_limit)
        self.velocity_sp = vel_sp
        vel = state.velocity

        # Velocity -> acceleration (PID with derivative on the measurement).
        if self._prev_vel is not None:
            a = dt / (dt + 0.02)  # 8 Hz low-pass on the differentiated velocity
            for i in range(3):
                raw = (vel[i] - self._prev_vel[i]) / dt
                self._vel_dot[i] += a * (raw - self._vel_dot[i])
        self._prev_vel = vel
        err = [vel_sp[i] - vel[i] for i in range(3)]
        acc = [
            g.vxy_p * err[0] + self._vel_int[0] - g.vxy_d * self._vel_dot[0],
            g.vxy_p * err[1] + self._vel_int[1] - g.vxy_d * self._vel_dot[1],
            g.vz_p * err[2] + self._vel_int[2] - g.vz_d * self._vel_dot[2],
        ]

        # Acceleration -> thrust vector (PX4 _accelerationControl).
        bz = (-acc[0], -acc[1], G)
        n = math.sqrt(bz[0] ** 2 + bz[1] ** 2 + bz[2] ** 2)
        bz = (bz[0] / n, bz[1] / n, bz[2] / n)
        tilt = math.acos(_clip(bz[2], -1.0, 1.0))
        if tilt > g.tilt_max:
            s = math.sin(g.tilt_max) / math.sqrt(bz[0] ** 2 + bz[1] ** 2)
            bz = (bz[0] * s, bz[1] * s, math.cos(g.tilt_max))
        thrust_z = acc[2] * (g.hover_thrust / G) - g.hover_thrust
        collective = thrust_z / bz[2]  # negative: thrust points up
        collective_sat = _clip(-collective, g.thr_min, g.thr_max)

        # Integrate with anti-windup: stop integrating into a saturated thrust.
        wanted = -collective
        if not ((wanted > g.thr_max and err[2] < 0.0) or (wanted < g.thr_min and err[2] > 0.0)):
            self._vel_int[2] = _clip(self._vel_int[2] + g.vz_i * err[2] * dt, -G, G)
        for i in range(2):
            self._vel_int[i] = _clip(self._vel_int[i] + g.vxy_i * err[i] * dt, -4.0, 4.0)

        self.collective = collective_sat
        q_sp = attitude_from_body_z(bz, yaw_sp)
        self.attitude_sp = q_sp
        return self.attitude_step(state, q_sp, collective_sat, sp.yawspeed)

    def tilt_step(
        self, state: VehicleState, roll: float, pitch: float, yaw: float, vz_sp: float, yawspeed: float
    ) -> list[float]:
        """PX4's Altitude mode: the tilt as the sticks ask, the thrust from the vertical velocity loop
        (climb rate `vz_sp`, down positive), tilted thrust compensated."""
        g, dt = self.gains, self.dt
        err = vz_sp - state.velocity[2]
        acc_z = g.vz_p * err + self._vel_int[2]
        self._vel_int[2] = _clip(self._vel_int[2] + g.vz_i * err * dt, -G, G)
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        collective = _clip(g.hover_thrust * (1.0 - acc_z / G) / tilt, g.thr_min, g.thr_max)
        self.collective = collective
        self.velocity_sp = (0.0, 0.0, vz_sp)
        return self.attitude_step(state, quat_from_euler(roll, pitch, yaw), collective, yawspeed)

    def attitude_step(
        self, state: VehicleState, q_sp: Quat, collective: float, yawspeed_ff: float = 0.0
    ) -> list[float]:
        """Attitude -> rates -> torques -> mixer (PX4 AttitudeControl + RateControl)."""
        g = self.gains
        q = state.attitude
        e_z = quat_dcm_z(q)
        e_z_d = quat_dcm_z(q_sp)
        qd_red = quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = q_sp
        else:
            qd_red = quat_mul(qd_red, q)
        q_mix = quat_canonical(quat_mul(quat_conj(qd_red), q_sp))
        w = g.yaw_weight
        c0 = _clip(q_mix[0], -1.0, 1.0)
        c3 = _clip(q_mix[3], -1.0, 1.0)
        qd = quat_mul(qd_red, (math.cos(w * math.acos(c0)), 0.0, 0.0, math.sin(w * math.asin(c3))))
        qe = quat_canonical(quat_mul(quat_conj(q), qd))
        rate_sp = [2.0 * qe[1] * g.att_p[0], 2.0 * qe[2] * g.att_p[1], 2.0 * qe[3] * g.att_p[2]]
        if yawspeed_ff:
            ff = quat_rotate(quat_conj(q), (0.0, 0.0, yawspeed_ff))
            for i in range(3):
                rate_sp[i] += ff[i]
        return self.rates_step(state, (rate_sp[0], rate_sp[1], rate_sp[2]), collective)

    def rates_step(self, state: VehicleState, rate_sp: Vec3, collective: float) -> list[float]:
        """Body rates (rad/s, clipped to the rate limits) -> torques -> mixer (PX4 RateControl)."""
        g, dt = self.gains, self.dt
        rate_sp = [_clip(rate_sp[i], -g.rate_max[i], g.rate_max[i]) for i in range(3)]
        rates = state.rates
        if self._prev_rates is not None:
            a = dt / (dt + 0.005)  # 30 Hz low-pass on angular acceleration (PX4 MC_DTERM_CUTOFF)
            for i in range(3):
                raw = (rates[i] - self._prev_rates[i]) / dt
                self._rate_dot[i] += a * (raw - self._rate_dot[i])
        self._prev_rates = rates
        torque = [0.0, 0.0, 0.0]
        for i in range(3):
            e = rate_sp[i] - rates[i]
            torque[i] = g.rate_p[i] * e + self._rate_int[i] - g.rate_d[i] * self._rate_dot[i]
            self._rate_int[i] = _clip(self._rate_int[i] + g.rate_i[i] * e * dt, -0.3, 0.3)
        return mix_quad_x(
            collective,
            _clip(torque[0], -1.0, 1.0),
            _clip(torque[1], -1.0, 1.0),
            _clip(torque[2], -1.0, 1.0),
        )


def esc_from_thrust(thrusts: list[float]) -> list[float]:
    """ESC commands for normalised thrusts: JSBSim's propellers give thrust ~ command^2."""
    return [max(ESC_IDLE, math.sqrt(t)) if t > 0.0 else ESC_IDLE for t in thrusts]
