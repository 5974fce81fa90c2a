"""Rotations and geodesy shared by the vehicle model and the autopilot.

Quaternions are (w, x, y, z) tuples, Hamilton convention, rotating body
vectors into the local NED frame. Plain tuples and `math` beat NumPy by an
order of magnitude for 3-vectors in the 250 Hz loop, hence no arrays here.
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    cr, sr = math.cos(roll * 0.5), math.sin(roll * 0.5)
    cp, sp = math.cos(pitch * 0.5), math.sin(pitch * 0.5)
    cy, sy = math.cos(yaw * 0.5), math.sin(yaw * 0.5)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_canonical(q: Quat) -> Quat:
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def quat_normalized(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_dcm_z(q: Quat) -> Vec3:
    """Third column of the rotation matrix: the body z axis in NED."""
    w, x, y, z = q
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate body vector v into the NED frame."""
    p = quat_mul(quat_mul(q, (0.0, v[0], v[1], v[2])), quat_conj(q))
    return (p[1], p[2], p[3])


def quat_between(a: Vec3, b: Vec3) -> Quat:
    """Shortest rotation taking unit vector a onto unit vector b."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if dot < -1.0 + 1e-6:
        # Opposite vectors: rotate half a turn about any axis orthogonal to a.
        ox, oy, oz = (0.0, -a[2], a[1]) if abs(a[0]) < 0.9 else (-a[2], 0.0, a[0])
        n = math.sqrt(ox * ox + oy * oy + oz * oz)
        return (0.0, ox / n, oy / n, oz / n)
    return quat_normalized((1.0 + dot, cx, cy, cz))


def wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class LocalFrame:
    """Flat-earth NED frame tangent at a reference point (as PX4's map projection)."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.lat_deg, self.lon_deg, self.alt_m = lat_deg, lon_deg, alt_m
        lat = math.radians(lat_deg)
        s = math.sin(lat)
        denom = math.sqrt(1.0 - WGS84_E2 * s * s)
        self._r_north = WGS84_A * (1.0 - WGS84_E2) / denom**3
        self._r_east = WGS84_A / denom * math.cos(lat)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> Vec3:
        return (
            math.radians(lat_deg - self.lat_deg) * self._r_north,
            math.radians(lon_deg - self.lon_deg) * self._r_east,
            self.alt_m - alt_m,
        )

    def to_global(self, north: float, east: float, down: float) -> Vec3:
        return (
            self.lat_deg + math.degrees(north / self._r_north),
            self.lon_deg + math.degrees(east / self._r_east),
            self.alt_m - down,
        )
