"""The geofence as PX4's navigator checks it: the cylinder around home (GF_MAX_HOR_DIST, GF_MAX_VER_DIST)
and the zones a ground station uploads as the fence list (MAV_MISSION_TYPE_FENCE): inclusion and exclusion
polygons and circles. The vehicle breaches it when it is outside the cylinder, outside every inclusion
zone (when there is one) or inside an exclusion zone; GF_ACTION answers (service/autopilot.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from skytrack.service.mission import MissionItem, MissionResult
from skytrack.sim.geometry import LocalFrame

POLYGON_INCLUSION = 5001  # MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (param1: vertices in the polygon)
POLYGON_EXCLUSION = 5002
CIRCLE_INCLUSION = 5003  # MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION (param1: radius, m)
CIRCLE_EXCLUSION = 5004
RALLY_POINT = 5100  # MAV_CMD_NAV_RALLY_POINT
FENCE_COMMANDS = {POLYGON_INCLUSION, POLYGON_EXCLUSION, CIRCLE_INCLUSION, CIRCLE_EXCLUSION}


@dataclass(frozen=True, slots=True)
class Zone:
    inclusion: bool
    vertices: tuple[tuple[float, float], ...] = ()  # a polygon (north, east), or
    centre: tuple[float, float] = (0.0, 0.0)  # a circle's centre and radius
    radius: float = 0.0

    def contains(self, n: float, e: float) -> bool:
        if not self.vertices:
            return math.hypot(n - self.centre[0], e - self.centre[1]) <= self.radius
        inside = False  # ray casting along +east
        pts = self.vertices
        for (n1, e1), (n2, e2) in zip(pts, pts[1:] + pts[:1]):
            if (n1 > n) != (n2 > n):
                e_cross = e1 + (n - n1) * (e2 - e1) / (n2 - n1)
                if e < e_cross:
                    inside = not inside
        return inside


def validate_fence_item(item: MissionItem) -> MissionResult:
    """Why an uploaded fence or rally item is refused, or ACCEPTED."""
    if item.command == RALLY_POINT:
        return MissionResult.ACCEPTED
    if item.command not in FENCE_COMMANDS:
        return MissionResult.UNSUPPORTED
    if not (-90e7 <= item.x <= 90e7):
        return MissionResult.INVALID_PARAM5_X
    if not (-180e7 <= item.y <= 180e7):
        return MissionResult.INVALID_PARAM6_Y
    if item.command in (POLYGON_INCLUSION, POLYGON_EXCLUSION):
        if not (math.isfinite(item.param1) and item.param1 >= 3):
            return MissionResult.INVALID_PARAM1
    elif not (math.isfinite(item.param1) and item.param1 > 0):
        return MissionResult.INVALID_PARAM1
    return MissionResult.ACCEPTED


def zones_of(items: list[MissionItem], frame: LocalFrame) -> list[Zone]:
    """The fence list as zones in the local frame: consecutive polygon vertices grouped by their count."""
    zones: list[Zone] = []
    i = 0
    while i < len(items):
        item = items[i]
        n, e, _ = frame.to_ned(item.lat_deg, item.lon_deg, frame.alt_m)
        if item.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            zones.append(Zone(item.command == CIRCLE_INCLUSION, centre=(n, e), radius=item.param1))
            i += 1
        elif item.command in (POLYGON_INCLUSION, POLYGON_EXCLUSION):
            count = int(item.param1)
            group = items[i : i + count]
            if len(group) == count and all(g.command == item.command for g in group):
                vertices = tuple(frame.to_ned(g.lat_deg, g.lon_deg, frame.alt_m)[:2] for g in group)
                zones.append(Zone(item.command == POLYGON_INCLUSION, vertices=vertices))
            i += max(count, 1)
        else:
            i += 1  # a rally point
    return zones


def zone_breach(zones: list[Zone], n: float, e: float) -> str | None:
    """Why (n, e) breaches the uploaded zones, or None."""
    inclusions = [z for z in zones if z.inclusion]
    if inclusions and not any(z.contains(n, e) for z in inclusions):
        return "outside the inclusion fence"
    if any(z.contains(n, e) for z in zones if not z.inclusion):
        return "inside an exclusion fence"
    return None
