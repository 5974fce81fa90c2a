"""The city and what moves in it.

A seeded grid city centred on home: roads every `block_m` metres with lane
markings, sidewalks, and blocks of buildings, parking lots or parks with
trees; street trees whose crowns overhang the kerb. Cars drive the road
network on the right-hand lane, slowing for turns and stopping at junctions;
pedestrians walk the sidewalk rings around the blocks. Everything is in the
local NED frame at home, ground at down = 0, and deterministic for a seed.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from skytrack.sim.scenario import Behaviour, Scenario, TargetKind, TargetSpec, WorldSpec

ASPHALT = (72, 72, 76)  # BGR
SIDEWALK = (165, 168, 170)
GRASS = (60, 125, 70)
PARKING = (95, 95, 98)
MARKING = (220, 220, 225)
TURN_SPEED = 4.0
CAR_ACCEL = 2.5
LANE_OFFSET = 2.0


@dataclass
class Box:
    """An axis-aligned box on the ground (buildings) or a yawed one (targets)."""

    north: float
    east: float
    length: float  # along heading
    width: float
    height: float
    colour: tuple[int, int, int]  # BGR
    yaw: float = 0.0


@dataclass
class Tree:
    north: float
    east: float
    crown_height: float  # centre of the crown above ground
    radius: float
    colour: tuple[int, int, int]


@dataclass
class City:
    spec: WorldSpec
    lines: np.ndarray  # road centre coordinates (same for north and east)
    buildings: list[Box]
    trees: list[Tree]
    parking: list[tuple[float, float, float, float]]  # n0, e0, n1, e1
    texture: np.ndarray  # BGR ground, row 0 = north edge
    parked: list[Box] = field(default_factory=list)

    @property
    def half(self) -> float:
        return self.spec.size_m / 2

    def nearest_line(self, x: float) -> float:
        return float(self.lines[np.argmin(np.abs(self.lines - x))])


_CITIES: OrderedDict[tuple[str, int], City] = OrderedDict()
CITY_CACHE = 4


def city_for(spec: WorldSpec, seed: int) -> City:
    """The city for a spec and seed, built once per process (training resets reuse it).

    Each caller gets its own lists, so editing one world's trees leaves the
    others alone; the ground texture is shared, read-only.
    """
    key = (spec.model_dump_json(), seed)
    city = _CITIES.get(key)
    if city is None:
        city = build_city(spec, seed)
        city.texture.flags.writeable = False
        _CITIES[key] = city
        while len(_CITIES) > CITY_CACHE:
            _CITIES.popitem(last=False)
    _CITIES.move_to_end(key)
    return replace(
        city,
        buildings=list(city.buildings),
        trees=list(city.trees),
        parking=list(city.parking),
        parked=list(city.parked),
    )


def build_city(spec: WorldSpec, seed: int) -> City:
    rng = np.random.default_rng([seed, 11])
    half = spec.size_m / 2
    m = int((half - spec.road_width_m) // spec.block_m)
    lines = np.arange(-m, m + 1) * spec.block_m  # a road always runs through home
    hw = spec.road_width_m / 2
    kerb = hw + spec.sidewalk_m
    res = spec.texture_res_m
    px = int(round(spec.size_m / res))
    tex = np.empty((px, px, 3), np.uint8)
    tex[:] = GRASS
    # grass that a tracker can see move: low-frequency colour variation
    var = cv2.resize(rng.normal(0, 9, (px // 40 + 2, px // 40 + 2, 3)).astype(np.float32), (px, px))
    fine = rng.normal(0, 6, (px, px, 1)).astype(np.float32)
    tex = np.clip(tex.astype(np.float32) + var + fine, 0, 255).astype(np.uint8)

    def to_px(n: float, e: float) -> tuple[int, int]:
        return int(round((e + half) / res)), int(round((half - n) / res))

    def rect(n0: float, e0: float, n1: float, e1: float, colour, thickness: int = -1) -> None:
        cv2.rectangle(
            tex, to_px(max(n0, n1), min(e0, e1)), to_px(min(n0, n1), max(e0, e1)), colour, thickness
        )

    for c in lines:
        rect(c - kerb, -half, c + kerb, half, SIDEWALK)
        rect(-half, c - kerb, half, c + kerb, SIDEWALK)
    for c in lines:
        rect(c - hw, -half, c + hw, half, ASPHALT)
        rect(-half, c - hw, half, c + hw, ASPHALT)
    dash = max(1, int(0.15 / res))
    for c in lines:
        for s in np.arange(-half, half, 6.0):
            if not any(abs(s + 1.5 - x) < kerb + 1.5 for x in lines):
                cv2.line(tex, to_px(c, s), to_px(c, s + 3.0), MARKING, dash)
                cv2.line(tex, to_px(s, c), to_px(s + 3.0, c), MARKING, dash)

    buildings: list[Box] = []
    trees: list[Tree] = []
    parking: list[tuple[float, float, float, float]] = []
    for i in range(len(lines) - 1):
        for j in range(len(lines) - 1):
            n0, n1 = lines[i] + kerb + 1.0, lines[i + 1] - kerb - 1.0
            e0, e1 = lines[j] + kerb + 1.0, lines[j + 1] - kerb - 1.0
            centre = math.hypot((n0 + n1) / 2, (e0 + e1) / 2) / half
            kind = rng.choice(["buildings", "parking", "park"], p=[0.6, 0.15, 0.25])
            if kind == "buildings":
                lots = int(rng.integers(2, 4))
                dn = (n1 - n0) / lots
                de = (e1 - e0) / 2
                for a in range(lots):
                    for b in range(2):
                        if rng.random() < 0.15:
                            continue
                        setback = rng.uniform(1.0, 4.0)
                        ln, le = dn - 2 * setback, de - 2 * setback
                        height = rng.uniform(6.0, 14.0) + rng.uniform(0.0, 22.0) * (1.0 - min(1.0, centre))
                        grey = int(rng.integers(110, 200))
                        tint = rng.integers(-20, 21, 3)
                        colour = tuple(int(np.clip(grey + t, 0, 255)) for t in tint)
                        buildings.append(
                            Box(n0 + dn * (a + 0.5), e0 + de * (b + 0.5), ln, le, height, colour)
                        )
                        rect(
                            n0 + dn * a + setback,
                            e0 + de * b + setback,
                            n0 + dn * (a + 1) - setback,
                            e0 + de * (b + 1) - setback,
                            (90, 90, 90),
                        )
            elif kind == "parking":
                parking.append((n0, e0, n1, e1))
                rect(n0, e0, n1, e1, PARKING)
                for e in np.arange(e0 + 2.5, e1 - 1.0, 2.6):
                    for row in (n0 + 1.0, n1 - 6.0):
                        cv2.line(tex, to_px(row, e), to_px(row + 5.0, e), MARKING, dash)
            else:
                for _ in range(int(rng.integers(6, 16))):
                    trees.append(_tree(rng, rng.uniform(n0, n1), rng.uniform(e0, e1)))
    if spec.street_trees:
        for c in lines[1::2]:  # every other east-west road is an avenue
            for s in np.arange(-half + 12.0, half - 12.0, 11.0):
                if all(abs(s - x) > kerb + 4.0 for x in lines):
                    for side in (1.0, -1.0):
                        trees.append(_tree(rng, c + side * (hw + 1.2), s, radius=(3.0, 4.0)))
    city = City(spec, lines, buildings, trees, parking, tex)
    city.parked = _parked_cars(city, rng)
    return city


def _tree(rng: np.random.Generator, n: float, e: float, radius=(2.0, 3.5)) -> Tree:
    r = float(rng.uniform(*radius))
    g = int(rng.integers(70, 120))
    return Tree(float(n), float(e), r + rng.uniform(2.5, 4.0), r, (int(g * 0.4), g, int(g * 0.45)))


CAR_COLOURS = [(200, 30, 30), (30, 30, 200), (230, 230, 230), (20, 20, 20), (140, 140, 150), (200, 180, 40)]


def _parked_cars(city: City, rng: np.random.Generator) -> list[Box]:
    cars = []
    for _ in range(city.spec.parked_cars):
        if city.parking and rng.random() < 0.6:
            n0, e0, n1, e1 = city.parking[int(rng.integers(len(city.parking)))]
            n = n0 + 3.5 if rng.random() < 0.5 else n1 - 3.5
            e = float(rng.uniform(e0 + 2.0, e1 - 2.0))
            yaw = 0.0 if rng.random() < 0.5 else math.pi  # stalls run north-south
        else:
            c = float(rng.choice(city.lines))
            s = float(rng.uniform(-city.half + 20, city.half - 20))
            if min(abs(s - x) for x in city.lines) < city.spec.road_width_m + 6:
                continue
            n, e, yaw = c - city.spec.road_width_m / 2 + 1.1, s, math.pi / 2
        rgb = CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]
        cars.append(Box(n, e, 4.5, 1.8, 1.5, (rgb[2], rgb[1], rgb[0]), yaw))
    return cars


# ---------------------------------------------------------------------- targets


@dataclass
class TargetState:
    id: str
    kind: TargetKind
    north: float
    east: float
    yaw: float
    speed: float
    box: Box


def _lane(road: float, yaw: float) -> float:
    """The centre line of the lane heading `yaw` on the road whose centre is at `road` (a north-south road's
    east, an east-west road's north): right-hand traffic keeps it LANE_OFFSET right of the heading."""
    if abs(math.cos(yaw)) > 0.5:  # along a north-south road: east of its centre going north
        return road + LANE_OFFSET * (1 if math.cos(yaw) > 0 else -1)
    return road - LANE_OFFSET * (1 if math.sin(yaw) > 0 else -1)  # east-west: south of it going east


class Target:
    """A car or pedestrian moving by its behaviour; `state` is where it is now."""

    def __init__(self, spec: TargetSpec, city: City, rng: np.random.Generator) -> None:
        self.spec = spec
        self.city = city
        self.rng = rng
        length, width, height = spec.size
        r, g, b = spec.colour
        self.box = Box(spec.start[0], spec.start[1], length, width, height, (b, g, r))
        self.speed = 0.0
        self.yaw = 0.0
        self._visual_yaw: float | None = None
        self._stop_left = 0.0
        # a turn under way: (new heading, where along this road, the junction, the heading after that or None)
        self._turn: tuple[float, float, tuple[float, float], float | None] | None = None
        self._route_i = 1
        self.n, self.e = spec.start
        if spec.behaviour is Behaviour.ROAD:
            self._snap_to_lane()
        elif spec.behaviour is Behaviour.WALK:
            self._snap_to_sidewalk()
        elif spec.behaviour is Behaviour.ROUTE:
            self.n, self.e = spec.route[0]
            self.yaw = math.atan2(spec.route[1][1] - self.e, spec.route[1][0] - self.n)

    # The road network is a grid: a car is on a north-south road (constant east)
    # or an east-west road (constant north), heading along it.
    def _snap_to_lane(self) -> None:
        c = self.city
        ln, le = c.nearest_line(self.n), c.nearest_line(self.e)
        if abs(self.e - le) <= abs(self.n - ln):  # on a north-south road
            self.yaw = 0.0 if self.rng.random() < 0.5 else math.pi
            self._road = ("ns", le)
        else:
            self.yaw = math.pi / 2 if self.rng.random() < 0.5 else -math.pi / 2
            self._road = ("ew", ln)
        self._place_on_lane()
        self._next_junction = self._junction_ahead()

    def _place_on_lane(self) -> None:
        axis, c = self._road
        if axis == "ns":
            self.e = _lane(c, self.yaw)
        else:
            self.n = _lane(c, self.yaw)

    def _junction_ahead(self, beyond: float | None = None) -> float:
        """The next junction along the road (past `beyond`, the one being crossed, if given)."""
        axis, _ = self._road
        s = self.n if axis == "ns" else self.e
        direction = math.cos(self.yaw) if axis == "ns" else math.sin(self.yaw)
        margin = 0.5
        if beyond is not None:
            s = beyond
        else:
            margin += LANE_OFFSET  # a car placed inside a junction drives on through it
        ahead = [x for x in self.city.lines if (x - s) * direction > margin]
        if not ahead:  # a stub to the city's edge: its end is where the car turns round
            return math.copysign(self.city.half - 10.0, direction)
        return float(min(ahead, key=lambda x: abs(x - s)))

    def _snap_to_sidewalk(self) -> None:
        c = self.city
        offset = c.spec.road_width_m / 2 + c.spec.sidewalk_m / 2
        ln, le = c.nearest_line(self.n), c.nearest_line(self.e)
        if abs(self.e - le) <= abs(self.n - ln):
            self.e = le + (offset if self.e >= le else -offset)
            self.yaw = 0.0
        else:
            self.n = ln + (offset if self.n >= ln else -offset)
            self.yaw = math.pi / 2
        self._walk_timer = 0.0
        self.speed = self.spec.speed_mps

    def step(self, dt: float) -> None:
        b = self.spec.behaviour
        if b is Behaviour.ROAD:
            self._drive(dt)
        elif b is Behaviour.ROUTE:
            self._follow_route(dt)
        elif b is Behaviour.WALK:
            self._walk(dt)
        # what is drawn turns smoothly even where the path has a corner
        if self._visual_yaw is None:
            self._visual_yaw = self.yaw
        err = (self.yaw - self._visual_yaw + math.pi) % (2 * math.pi) - math.pi
        rate = 1.6 if self.spec.kind is TargetKind.CAR else 4.0
        self._visual_yaw += max(-rate * dt, min(rate * dt, err))

    def _drive(self, dt: float) -> None:
        if self._stop_left > 0:
            self._stop_left -= dt
            self.speed = 0.0
            return
        axis, _ = self._road
        s = self.n if axis == "ns" else self.e
        direction = math.cos(self.yaw) if axis == "ns" else math.sin(self.yaw)
        # first to the junction's entry, then (turning) on to where the new lane crosses this one
        goal = self._next_junction - direction * LANE_OFFSET if self._turn is None else self._turn[1]
        dist = (goal - s) * direction
        cruise = self.spec.speed_mps
        brake_to = math.sqrt(TURN_SPEED**2 + 2 * CAR_ACCEL * max(0.0, dist))
        target = min(cruise, brake_to)
        self.speed += max(-CAR_ACCEL * dt * 2, min(CAR_ACCEL * dt, target - self.speed))
        step = self.speed * dt
        if step >= dist:
            s = goal
            if self._turn is None:
                self._choose_turn()
            else:
                self._take_turn()
        else:
            s += step * direction
        if axis == "ns":
            self.n = s
        else:
            self.e = s

    def _choose_turn(self) -> None:
        """At a junction's entry: pick the way on (no U-turns unless nothing else is possible) and
        perhaps stop a while, as at a stop line."""
        axis, c = self._road
        j = self._next_junction
        junction = (j, c) if axis == "ns" else (c, j)  # (north, east) of the junction
        options = []
        for yaw in (0.0, math.pi / 2, math.pi, -math.pi / 2):
            if abs(((yaw - self.yaw + math.pi) % (2 * math.pi)) - math.pi) > 3.0:
                continue
            at, direction = (
                (junction[0], math.cos(yaw)) if abs(math.cos(yaw)) > 0.5 else (junction[1], math.sin(yaw))
            )
            if ((self.city.lines - at) * direction > 0.5).any():  # a road to another junction, not a stub
                options.append(yaw)
        if not options:
            options = [self.yaw + math.pi]
        new_yaw = options[int(self.rng.integers(len(options)))]
        new_yaw = math.atan2(math.sin(new_yaw), math.cos(new_yaw))
        turn = (new_yaw - self.yaw + math.pi) % (2 * math.pi) - math.pi
        if abs(turn) < 1.0:  # straight on: the next junction is the one after
            self._next_junction = self._junction_ahead(beyond=j)
        elif abs(turn) > 3.0:  # a U-turn: two left turns in the junction
            left = math.atan2(math.sin(self.yaw - math.pi / 2), math.cos(self.yaw - math.pi / 2))
            self._turn = (left, _lane(j, left), junction, new_yaw)
        else:
            self._turn = (new_yaw, _lane(j, new_yaw), junction, None)
        if self.rng.random() < self.spec.stop_probability:
            self._stop_left = float(self.rng.uniform(*self.spec.stop_s))

    def _take_turn(self) -> None:
        """On the new lane's line: head along it (the drawn heading follows smoothly)."""
        new_yaw, _, junction, then = self._turn
        self._turn = None
        if abs(math.cos(new_yaw)) > 0.5:
            self._road = ("ns", junction[1])
            along = junction[0]
        else:
            self._road = ("ew", junction[0])
            along = junction[1]
        self.yaw = new_yaw
        self._place_on_lane()
        if then is not None:
            self._turn = (then, _lane(along, then), junction, None)
        else:
            self._next_junction = self._junction_ahead(beyond=along)

    def _follow_route(self, dt: float) -> None:
        route = self.spec.route
        if self._route_i >= len(route):
            self.speed = 0.0
            return
        tn, te = route[self._route_i]
        dn, de = tn - self.n, te - self.e
        dist = math.hypot(dn, de)
        self.speed = self.spec.speed_mps
        step = self.speed * dt
        if dist <= step:
            self.n, self.e = tn, te
            self._route_i += 1
            if self._route_i >= len(route) and self.spec.loop:
                self._route_i = 0
            return
        self.yaw = math.atan2(de, dn)
        self.n += dn / dist * step
        self.e += de / dist * step

    def _walk(self, dt: float) -> None:
        c = self.city
        self._walk_timer -= dt
        if self._walk_timer <= 0:
            self._walk_timer = float(self.rng.uniform(3.0, 10.0))
            roll = self.rng.random()
            if roll < 0.15:
                self.speed = 0.0
            else:
                lo = min(0.5, self.spec.speed_mps)
                self.speed = float(self.rng.uniform(lo, self.spec.speed_mps))
                if roll < 0.35:
                    self.yaw += math.pi
        step = self.speed * dt
        n, e = self.n + step * math.cos(self.yaw), self.e + step * math.sin(self.yaw)
        # at a corner of the block, turn onto the crossing sidewalk
        offset = c.spec.road_width_m / 2 + c.spec.sidewalk_m / 2
        if abs(n) > c.half - 5 or abs(e) > c.half - 5:
            self.yaw += math.pi
            return
        ln, le = c.nearest_line(n), c.nearest_line(e)
        at_corner = abs(abs(n - ln) - offset) < 0.3 and abs(abs(e - le) - offset) < 0.3
        if at_corner and self.rng.random() < 0.5 * dt * 10:
            self.yaw += math.pi / 2 * (1 if self.rng.random() < 0.5 else -1)
            self.yaw = round(self.yaw / (math.pi / 2)) * (math.pi / 2)
        self.n, self.e = n, e

    @property
    def state(self) -> TargetState:
        yaw = self._visual_yaw if self._visual_yaw is not None else self.yaw
        self.box.north, self.box.east, self.box.yaw = self.n, self.e, yaw
        return TargetState(self.spec.id, self.spec.kind, self.n, self.e, yaw, self.speed, self.box)


class World:
    """City plus targets, stepped at the world rate.

    The scenario's seed makes the city; `episode_seed`, when given, varies the
    targets' choices (turns, stops, walks) over the same city.
    """

    def __init__(self, scenario: Scenario, episode_seed: int | None = None) -> None:
        self.scenario = scenario
        self.city = city_for(scenario.world, scenario.seed)
        extra = [] if episode_seed is None else [episode_seed]
        self.targets = [
            Target(spec, self.city, np.random.default_rng([scenario.seed, 23, i, *extra]))
            for i, spec in enumerate(scenario.targets)
        ]
        self.time_s = 0.0
        self.takeoff_time_s: float | None = (
            None  # set by the simulator when the vehicle first leaves the ground
        )

    def vehicle_took_off(self) -> None:
        if self.takeoff_time_s is None:
            self.takeoff_time_s = self.time_s

    def _departed(self, t: Target) -> bool:
        spec = t.spec
        since = 0.0 if spec.depart == "start" else self.takeoff_time_s
        return since is not None and self.time_s >= since + spec.depart_delay_s

    def step(self, dt: float) -> None:
        for t in self.targets:
            if self._departed(t):
                t.step(dt)
        self.time_s += dt

    def target_states(self) -> list[TargetState]:
        return [t.state for t in self.targets]
