"""The stabilised gimbal camera and its renderer.

A pinhole camera hangs under the vehicle on a two-axis gimbal that holds roll
level, pitch in the earth frame and yaw either relative to the vehicle
(follow) or in the earth frame (lock), slewing at a limited rate towards the
setpoint that MAVLink's gimbal commands give.

The renderer draws, per frame: the ground as one perspective warp of the
city's top-down texture (a plane maps to the image by a homography), the sky
above the horizon, then buildings, trees, parked cars and targets far to
near (painter's order) as shaded, hazed polygons clipped at the near plane.
It also returns, per target, the ground-truth box, the visible fraction
(occlusion by nearer objects and the frame edge) and the distance, from the
same projected polygons that were drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from skytrack.sim.geometry import Quat
from skytrack.sim.scenario import CameraConfig, LightingSpec
from skytrack.sim.world import Box, City, TargetState

NEAR = 0.5
SHIFT = 4  # sub-pixel bits for cv2 polygon drawing
SCALE = 1 << SHIFT
SKY = np.array([235, 206, 160], np.float32)  # BGR
HAZE = np.array([215, 210, 205], np.float32)
CAMERA_BELOW_M = 0.12
NOISE_BANK = 6


@dataclass(frozen=True, slots=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_config(cls, c: CameraConfig) -> Intrinsics:
        fx = (c.width / 2) / math.tan(math.radians(c.fov_deg) / 2)
        return cls(c.width, c.height, fx, fx, c.width / 2, c.height / 2)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]])


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Where the camera is (NED, m) and how it is turned (rotation camera -> NED)."""

    position: np.ndarray
    rotation: np.ndarray  # columns: image right, image down, optical axis, in NED
    pitch: float
    yaw: float  # earth frame

    @property
    def quaternion(self) -> Quat:
        m = self.rotation
        w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
        x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
        y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
        z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
        return (w, x, y, z)


def camera_rotation(pitch: float, yaw: float) -> np.ndarray:
    """Camera -> NED for a level camera turned to `yaw` and tilted by `pitch` (negative: down)."""
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    forward = np.array([cp * cy, cp * sy, -sp])
    right = np.array([-sy, cy, 0.0])
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


class Gimbal:
    """Pitch/yaw setpoints (rad) followed at the slew-rate limit."""

    def __init__(self, config: CameraConfig) -> None:
        self.pitch = self.pitch_sp = math.radians(config.pitch_deg)
        self.yaw = self.yaw_sp = math.radians(config.yaw_deg)  # relative to the vehicle unless locked
        self.yaw_lock = False
        self.rate = math.radians(config.slew_rate_dps)

    def set_target(self, pitch: float, yaw: float, yaw_lock: bool = False) -> None:
        """Point the camera; NaN keeps an axis where it is. Pitch is clamped to -90..+30 deg."""
        if math.isfinite(pitch):
            self.pitch_sp = max(-math.pi / 2, min(math.radians(30), pitch))
        if math.isfinite(yaw):
            self.yaw_sp = math.atan2(math.sin(yaw), math.cos(yaw))
            self.yaw_lock = yaw_lock

    def step(self, dt: float, vehicle_yaw: float) -> None:
        lim = self.rate * dt
        self.pitch += max(-lim, min(lim, self.pitch_sp - self.pitch))
        current = self.yaw + vehicle_yaw if self.yaw_lock else self.yaw
        target = self.yaw_sp
        err = math.atan2(math.sin(target - current), math.cos(target - current))
        current += max(-lim, min(lim, err))
        self.yaw = current - vehicle_yaw if self.yaw_lock else current

    def pose(self, vehicle_position, vehicle_yaw: float) -> CameraPose:
        yaw = vehicle_yaw + self.yaw
        pos = np.array([vehicle_position[0], vehicle_position[1], vehicle_position[2] + CAMERA_BELOW_M])
        return CameraPose(
            pos, camera_rotation(self.pitch, yaw), self.pitch, math.atan2(math.sin(yaw), math.cos(yaw))
        )


@dataclass(slots=True)
class TargetTruth:
    id: str
    kind: str
    box: tuple[float, float, float, float] | None  # x, y, w, h in pixels (clipped to the frame)
    visible_fraction: float
    distance_m: float
    north: float
    east: float
    yaw: float
    speed_mps: float
    # the fraction of its footprint inside the frame, hidden or not: where the camera points, apart from
    # occlusion (a car under a tree's crown in the frame's middle: visible 0, in frame 1)
    in_frame_fraction: float = 0.0


def sun_vector(time_of_day_h: float) -> np.ndarray:
    """Unit vector towards the sun in NED (a simple mid-latitude day arc)."""
    frac = (time_of_day_h - 6.0) / 12.0
    elevation = math.radians(max(4.0, 62.0 * math.sin(math.pi * min(max(frac, 0.0), 1.0))))
    azimuth = math.radians(90.0 + 180.0 * frac)
    return np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            -math.sin(elevation),
        ]
    )


def _light(lighting: LightingSpec) -> tuple[np.ndarray, np.ndarray]:
    """Sun direction and the colour scale of daylight (warm and dim near dawn and dusk)."""
    sun = sun_vector(lighting.time_of_day_h)
    elev = -sun[2]
    scale = 0.55 + 0.45 * min(1.0, elev / 0.6)
    warmth = max(0.0, 0.35 - elev) / 0.35
    tint = np.array([1.0 - 0.25 * warmth, 1.0 - 0.05 * warmth, 1.0 + 0.12 * warmth]) * scale  # BGR
    return sun, tint


def _box_corners(box: Box) -> np.ndarray:
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    hl, hw = box.length / 2, box.width / 2
    local = ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))
    pts = [(box.north + c * x - s * y, box.east + s * x + c * y) for x, y in local]
    return np.array([(n, e, 0.0) for n, e in pts] + [(n, e, -box.height) for n, e in pts])


FACES = ((4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))
_FACE_INDEX = np.array(FACES)  # face, corner -> corner index; face 0 is the roof


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman against z = NEAR in camera coordinates."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= NEAR, b[2] >= NEAR
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.empty((0, 3))


class Renderer:
    """Draws the city from a camera pose; deterministic for the scenario's seed."""

    def __init__(self, city: City, lighting: LightingSpec, camera: CameraConfig, seed: int = 0) -> None:
        self.city = city
        self.config = camera
        self.k = Intrinsics.from_config(camera)
        self.lighting = lighting
        self.sun, self.tint = _light(lighting)
        self.texture = cv2.multiply(
            city.texture, tuple(float(v) for v in self.tint) + (0.0,), dtype=cv2.CV_8U
        )
        self.sky = tuple(float(v) for v in np.clip(SKY * self.tint, 0, 255))
        self.haze_colour = np.clip(HAZE * self.tint, 0, 255)
        self._tint, self._haze = self.tint.tolist(), self.haze_colour.tolist()
        ground_edge = np.clip(np.array([60, 125, 70], np.float32) * self.tint, 0, 255)
        self.border = tuple(float(v) for v in ground_edge)
        half, res = city.half, city.spec.texture_res_m
        # texture pixel (col, row, 1) -> NED ground point relative to the origin
        self._tex_to_ned = np.array([[0.0, -res, half], [res, 0.0, -half], [0.0, 0.0, 0.0]])
        self._static = [("building", b, _box_corners(b)) for b in city.buildings]
        self._static += [("car", b, _box_corners(b)) for b in city.parked]
        self._static_centres = np.array(
            [[b.north, b.east, -b.height / 2] for _, b, _ in self._static]
        ).reshape(-1, 3)
        self._static_radius = np.array(
            [0.5 * math.sqrt(b.length**2 + b.width**2 + b.height**2) for _, b, _ in self._static]
        )
        self._trees = city.trees
        self._tree_centres = np.array([[t.north, t.east, -t.crown_height] for t in city.trees]).reshape(-1, 3)
        self._tree_radius = np.array([t.radius for t in city.trees])
        rng = np.random.default_rng([seed, 31])
        h, w = self.k.height, self.k.width
        self._noise = []
        if camera.noise_std > 0:
            for _ in range(NOISE_BANK):
                n = rng.normal(0.0, camera.noise_std, (h, w, 3))
                self._noise.append(
                    (np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8))
                )
        self._noise_rng = np.random.default_rng([seed, 37])
        self._last_centre_ray: np.ndarray | None = None
        tan_h = (w / 2) / self.k.fx
        tan_v = (h / 2) / self.k.fy
        # inward normals of the four side planes of the view frustum, in camera coordinates
        self._planes = np.array([[1, 0, tan_h], [-1, 0, tan_h], [0, 1, tan_v], [0, -1, tan_v]], np.float64)
        self._planes /= np.linalg.norm(self._planes, axis=1, keepdims=True)

    # ------------------------------------------------------------------ helpers

    def _shade(self, colour, normal, dist: float) -> tuple[float, float, float]:
        # per channel in plain floats: a few NumPy calls on 3-vectors cost more than the drawing
        sun = self.sun
        diffuse = max(0.0, float(normal[0] * sun[0] + normal[1] * sun[1] + normal[2] * sun[2]))
        light = 0.5 + 0.6 * diffuse
        c = [float(colour[i]) * self._tint[i] * light for i in range(3)]
        vis = self.lighting.haze_visibility_m
        if vis > 0:
            f = 1.0 - math.exp(-dist / vis)
            c = [c[i] * (1.0 - f) + self._haze[i] * f for i in range(3)]
        return tuple(0.0 if v < 0.0 else 255.0 if v > 255.0 else v for v in c)

    def _visible(self, centres_cam: np.ndarray, radius: np.ndarray) -> np.ndarray:
        if len(centres_cam) == 0:
            return np.zeros(0, bool)
        ok = centres_cam[:, 2] + radius > NEAR
        ok &= (centres_cam @ self._planes.T >= -radius[:, None]).all(axis=1)
        return ok

    def _project(self, cam: np.ndarray) -> np.ndarray:
        k = self.k
        z = cam[:, 2]
        return np.column_stack([k.fx * cam[:, 0] / z + k.cx, k.fy * cam[:, 1] / z + k.cy])

    def _box_polys(self, corners_world: np.ndarray, cam_pos: np.ndarray, rot: np.ndarray, centre: np.ndarray):
        """Visible faces of a box as projected polygons (fixed-point int32) with their normals."""
        cam = (corners_world - cam_pos) @ rot
        face_centres = corners_world[_FACE_INDEX].mean(axis=1)
        d = face_centres - centre  # the walls' outward normals, horizontal; the roof's is up
        d[:, 2] = 0.0
        normals = d / (np.sqrt((d * d).sum(axis=1)) + 1e-9)[:, None]
        normals[0] = (0.0, 0.0, -1.0)
        front = ((cam_pos - face_centres) * normals).sum(axis=1) > 0  # back faces are not drawn
        k = self.k
        out = []
        for i in np.flatnonzero(front):
            poly = cam[_FACE_INDEX[i]]
            if (poly[:, 2] < NEAR).any():
                poly = _clip_near(poly)
                if len(poly) < 3:
                    continue
            z = poly[:, 2]
            uv = np.empty((len(poly), 2))
            uv[:, 0] = k.fx * poly[:, 0] / z + k.cx
            uv[:, 1] = k.fy * poly[:, 1] / z + k.cy
            out.append(((uv * SCALE).round().astype(np.int32), normals[i]))
        return out

    # ------------------------------------------------------------------ the frame

    def render(self, pose: CameraPose, targets: list[TargetState]) -> tuple[np.ndarray, list[TargetTruth]]:
        k = self.k
        cam_pos, rot = pose.position, pose.rotation
        kr = k.matrix @ rot.T
        a = self._tex_to_ned.copy()
        a[:, 2] -= cam_pos  # ground point minus camera position, as a function of (col, row, 1)
        homography = kr @ a
        img = cv2.warpPerspective(
            self.texture,
            homography,
            (k.width, k.height),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=self.border,
        )
        if self.lighting.haze_visibility_m > 0:
            self._ground_haze(img, pose)

        # draw list: (distance, kind, payload)
        items: list[tuple[float, str, object]] = []
        if len(self._static):
            centres = (self._static_centres - cam_pos) @ rot
            for i in np.nonzero(self._visible(centres, self._static_radius))[0]:
                kind, box, corners = self._static[i]
                items.append((float(np.linalg.norm(self._static_centres[i] - cam_pos)), kind, (box, corners)))
        if len(self._trees):
            centres = (self._tree_centres - cam_pos) @ rot
            for i in np.nonzero(self._visible(centres, self._tree_radius))[0]:
                if centres[i, 2] > NEAR + self._tree_radius[i]:
                    items.append(
                        (float(np.linalg.norm(self._tree_centres[i] - cam_pos)), "tree", (i, centres[i]))
                    )
        for t in targets:
            box = t.box
            centre = np.array([box.north, box.east, -box.height / 2])
            items.append((float(np.linalg.norm(centre - cam_pos)), "target", (t, _box_corners(box))))
        items.sort(key=lambda it: -it[0])

        drawn: list[tuple[float, list[np.ndarray], tuple | None]] = []  # per item: polys, circle
        target_slots: list[tuple[int, TargetState, float]] = []
        for dist, kind, payload in items:
            if kind == "tree":
                i, c = payload
                tree = self._trees[i]
                uv = self._project(c[None, :])[0]
                r = k.fx * tree.radius / c[2]
                colour = self._shade(tree.colour, np.array([0.0, 0.0, -1.0]), dist)
                centre = (int(round(uv[0] * SCALE)), int(round(uv[1] * SCALE)))
                cv2.circle(img, centre, int(round(r * SCALE)), colour, -1, cv2.LINE_8, SHIFT)
                highlight = tuple(min(255.0, v * 1.18) for v in colour)
                hc = (int(round((uv[0] - 0.25 * r) * SCALE)), int(round((uv[1] - 0.25 * r) * SCALE)))
                cv2.circle(img, hc, int(round(0.55 * r * SCALE)), highlight, -1, cv2.LINE_8, SHIFT)
                drawn.append((dist, [], (centre, int(round(r * SCALE)))))
                continue
            if kind == "target":
                state, corners = payload
                box = state.box
            else:
                box, corners = payload
            centre_w = np.array([box.north, box.east, -box.height / 2])
            polys = self._box_polys(corners, cam_pos, rot, centre_w)
            for pts, normal in polys:
                cv2.fillConvexPoly(img, pts, self._shade(box.colour, normal, dist), cv2.LINE_8, SHIFT)
            if kind == "target":
                target_slots.append((len(drawn), state, dist))
            drawn.append((dist, [p for p, _ in polys], None))

        sky = self._sky_polygon(pose)
        if sky is not None:
            cv2.fillConvexPoly(img, sky, self.sky, cv2.LINE_8, SHIFT)
        truths = [self._truth(slot, state, dist, drawn) for slot, state, dist in target_slots]
        truth_by_id = {t.id: t for t in truths}
        truths = [truth_by_id[t.id] for t in targets]
        img = self._sensor_effects(img, pose)
        return img, truths

    def _ground_haze(self, img: np.ndarray, pose: CameraPose) -> None:
        k = self.k
        gw, gh = 40, 30
        u = (np.arange(gw) + 0.5) * k.width / gw
        v = (np.arange(gh) + 0.5) * k.height / gh
        uu, vv = np.meshgrid(u, v)
        rays = np.stack([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy, np.ones_like(uu)], axis=-1) @ pose.rotation.T
        down = np.maximum(rays[..., 2], 1e-3)
        dist = -pose.position[2] / down * np.linalg.norm(rays, axis=-1)
        f = (1.0 - np.exp(-dist / self.lighting.haze_visibility_m)).astype(np.float32)
        f = cv2.resize(f, (k.width, k.height), interpolation=cv2.INTER_LINEAR)
        haze = np.empty_like(img)
        haze[:] = self.haze_colour.astype(np.uint8)
        img[:] = cv2.blendLinear(img, haze, 1.0 - f, f)

    def _sky_polygon(self, pose: CameraPose) -> np.ndarray | None:
        """The part of the image whose rays do not hit the ground in front: a half-plane."""
        k = self.k
        r = pose.rotation[2]  # NED down component of a camera ray, per camera axis
        # ray down-component for pixel (u, v): a*u + b*v + c; sky where <= small margin
        a, b = r[0] / k.fx, r[1] / k.fy
        c = r[2] - r[0] * k.cx / k.fx - r[1] * k.cy / k.fy
        corners = np.array([[0, 0], [k.width, 0], [k.width, k.height], [0, k.height]], np.float64)
        vals = corners @ np.array([a, b]) + c
        margin = 0.02
        if (vals > margin).all():
            return None
        poly = []
        for i in range(4):
            p, q = corners[i], corners[(i + 1) % 4]
            vp, vq = vals[i] - margin, vals[(i + 1) % 4] - margin
            if vp <= 0:
                poly.append(p)
            if (vp <= 0) != (vq <= 0):
                t = vp / (vp - vq)
                poly.append(p + t * (q - p))
        if len(poly) < 3:
            return None
        return (np.array(poly) * SCALE).round().astype(np.int32)

    def _truth(self, slot: int, state: TargetState, dist: float, drawn) -> TargetTruth:
        k = self.k
        polys = drawn[slot][1]
        base = dict(
            id=state.id,
            kind=state.kind.value,
            distance_m=dist,
            north=state.north,
            east=state.east,
            yaw=state.yaw,
            speed_mps=state.speed,
        )
        if not polys:
            return TargetTruth(box=None, visible_fraction=0.0, **base)
        pts = np.concatenate(polys) / SCALE
        x0, y0 = np.floor(pts.min(axis=0)).astype(int)
        x1, y1 = np.ceil(pts.max(axis=0)).astype(int)
        w, h = x1 - x0 + 1, y1 - y0 + 1
        if w * h > 4 * k.width * k.height or x1 < 0 or y1 < 0 or x0 >= k.width or y0 >= k.height:
            return TargetTruth(box=None, visible_fraction=0.0, **base)
        mask = np.zeros((h, w), np.uint8)
        offset = np.array([x0, y0]) * SCALE
        for p in polys:
            cv2.fillConvexPoly(mask, p - offset, 1, cv2.LINE_8, SHIFT)
        total = int(mask.sum())
        if total == 0:
            return TargetTruth(box=None, visible_fraction=0.0, **base)
        fx0, fy0 = max(0, -x0), max(0, -y0)
        fx1, fy1 = min(w, k.width - x0), min(h, k.height - y0)
        in_frame = int(mask[fy0:fy1, fx0:fx1].sum()) / total
        for _, occ_polys, circle in drawn[slot + 1 :]:
            for p in occ_polys:
                cv2.fillConvexPoly(mask, p - offset, 0, cv2.LINE_8, SHIFT)
            if circle is not None:
                (cx, cy), r = circle
                cv2.circle(mask, (cx - offset[0], cy - offset[1]), r, 0, -1, cv2.LINE_8, SHIFT)
        inside = mask[fy0:fy1, fx0:fx1]
        visible = int(inside.sum())
        if visible == 0:
            return TargetTruth(box=None, visible_fraction=0.0, in_frame_fraction=in_frame, **base)
        ys, xs = np.nonzero(inside)
        bx0, by0 = xs.min() + fx0 + x0, ys.min() + fy0 + y0
        bx1, by1 = xs.max() + fx0 + x0, ys.max() + fy0 + y0
        box = (float(bx0), float(by0), float(bx1 - bx0 + 1), float(by1 - by0 + 1))
        return TargetTruth(box=box, visible_fraction=visible / total, in_frame_fraction=in_frame, **base)

    def _sensor_effects(self, img: np.ndarray, pose: CameraPose) -> np.ndarray:
        if self.config.motion_blur:
            ray = pose.rotation[:, 2]
            if self._last_centre_ray is not None:
                last_cam = pose.rotation.T @ self._last_centre_ray
                if last_cam[2] > 0.1:
                    du = self.k.fx * last_cam[0] / last_cam[2]
                    dv = self.k.fy * last_cam[1] / last_cam[2]
                    length = math.hypot(du, dv)
                    if length > 1.5:
                        n = int(min(31, length)) | 1
                        kernel = np.zeros((n, n), np.float32)
                        c = n // 2
                        cv2.line(
                            kernel,
                            (int(c - du / length * c), int(c - dv / length * c)),
                            (int(c + du / length * c), int(c + dv / length * c)),
                            1.0,
                            1,
                        )
                        kernel /= max(kernel.sum(), 1.0)
                        img = cv2.filter2D(img, -1, kernel)
            self._last_centre_ray = ray.copy()
        if self._noise:
            pos, neg = self._noise[int(self._noise_rng.integers(len(self._noise)))]
            img = cv2.subtract(cv2.add(img, pos), neg)
        return img
