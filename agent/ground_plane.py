"""Where a pixel lies on the ground: the camera's pose and a flat ground at the home's height.

A frame over Zenoh carries the camera's pose (`skytrack.ground.wire.FrameHeader`: its position in local NED
at home, and the rotation camera -> NED as a quaternion), and the simulator's frames carry the same. With it
a pixel's ray meets the ground plane (down = 0) at one point, and a ground point maps back to a pixel. On the
ground, two cars of one model that cross keep moving as they did (on one road, in opposite directions),
whereas in the frame of a camera that keeps one of them centred both move with the camera.

The ground is taken as flat at the home's height, as a follow-me autopilot takes it; a pixel whose ray does
not point below the horizon has no ground point (None).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MIN_DOWN = 1e-3  # a ray's down component below this (at or above the horizon) meets no ground


def rotation_of(quaternion) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in quaternion)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0:
        raise ValueError(f"the camera's attitude quaternion {quaternion} has no length")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True, slots=True)
class CameraView:
    """A pinhole camera's intrinsics (pixels) and pose: `position` in NED (m), `rotation` camera -> NED
    (columns: image right, image down, optical axis)."""

    fx: float
    fy: float
    cx: float
    cy: float
    position: np.ndarray
    rotation: np.ndarray

    @classmethod
    def of(cls, fx, fy, cx, cy, position, rotation) -> CameraView | None:
        """The view, or None where any value is not finite (a real camera without a pose sends NaN) or the
        camera is not above the ground."""
        position = np.asarray(position, float)
        rotation = np.asarray(rotation, float)
        values = np.concatenate([[fx, fy, cx, cy], position.ravel(), rotation.ravel()])
        if position.shape != (3,) or rotation.shape != (3, 3) or not np.isfinite(values).all():
            return None
        if not (fx > 0 and fy > 0 and position[2] < 0):
            return None
        return cls(float(fx), float(fy), float(cx), float(cy), position, rotation)

    @classmethod
    def from_header(cls, header) -> CameraView | None:
        """The view of a frame's header (`FrameHeader`), or None where it has no pose."""
        try:
            rotation = rotation_of(header.attitude)
        except ValueError:
            return None
        return cls.of(header.fx, header.fy, header.cx, header.cy, header.position, rotation)

    def to_ground(self, pixel) -> np.ndarray | None:
        """The ground point (north, east, m) the pixel (u, v) sees, or None above the horizon."""
        u, v = pixel
        ray = self.rotation @ np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        if ray[2] < MIN_DOWN:
            return None
        t = -self.position[2] / ray[2]
        return self.position[:2] + t * ray[:2]

    def to_pixel(self, ground) -> np.ndarray | None:
        """The pixel (u, v) a ground point (north, east) is seen at, or None behind the camera."""
        p = self.rotation.T @ (np.array([ground[0], ground[1], 0.0]) - self.position)
        if p[2] <= 0:
            return None
        return np.array([self.fx * p[0] / p[2] + self.cx, self.fy * p[1] / p[2] + self.cy])
