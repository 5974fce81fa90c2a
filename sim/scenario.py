"""Scenario files: the world, its targets, lighting, camera and weather, in TOML.

A scenario is a TOML file validated by `Scenario`; a bad file stops the
process at start with the file, the field and the reason. Built-in scenarios
live in `sim/scenarios/*.toml` and are loaded by name.

    name = "car-turns"
    seed = 3
    primary_target = "car-1"            # the one a tracker or agent should follow

    [world]
    size_m = 400                         # square city, centred on home
    block_m = 80                         # road spacing

    [lighting]
    time_of_day_h = 17.5                 # sun position and colour
    haze_visibility_m = 600              # 0: clear air

    [camera]                             # see CameraConfig
    fov_deg = 80

    [wind]                               # see sim.config.WindConfig
    north_mps = 2

    [[targets]]
    id = "car-1"
    kind = "car"                         # car | pedestrian
    behaviour = "road"                   # road | route | walk | static
    colour = [200, 30, 30]               # RGB
    speed_mps = 8
    start = [40, 0]                      # north, east (m); snapped to the road or sidewalk
    depart = "takeoff"                   # start (default) or takeoff: when it sets off
    depart_delay_s = 5                   # ... and how long after that
"""

from __future__ import annotations

import tomllib
from enum import Enum
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from skytrack.sim.config import NoiseConfig, WindConfig

BUILTIN_DIR = Path(__file__).with_name("scenarios")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TargetKind(str, Enum):
    CAR = "car"
    PEDESTRIAN = "pedestrian"


class Behaviour(str, Enum):
    ROAD = "road"  # cars: drive the road network, turning and stopping at random
    ROUTE = "route"  # follow the given waypoints (cars and pedestrians)
    WALK = "walk"  # pedestrians: random walk along the sidewalks
    STATIC = "static"  # stand still (parked cars, waiting people)


class TargetSpec(_Model):
    id: str = Field(min_length=1, max_length=32)
    kind: TargetKind
    behaviour: Behaviour
    colour: tuple[int, int, int] = Field((200, 30, 30), description="RGB, 0..255 each.")
    speed_mps: float = Field(8.0, ge=0.0, le=15.0, description="Cruise speed (pedestrians 0.5..2).")
    start: tuple[float, float] = Field((0.0, 0.0), description="North, east of home, m.")
    route: list[tuple[float, float]] = Field(default_factory=list, description="Waypoints for 'route'.")
    loop: bool = Field(True, description="Route: start over at the end (else stop there).")
    stop_probability: float = Field(
        0.3, ge=0.0, le=1.0, description="Road: chance of stopping at a junction."
    )
    stop_s: tuple[float, float] = Field((2.0, 6.0), description="Road: range of stop durations, s.")
    size_m: tuple[float, float, float] | None = Field(
        None, description="Length, width, height; default by kind."
    )
    depart: Literal["start", "takeoff"] = Field(
        "start",
        description="When the target sets off: at the simulation's start or when the vehicle first takes "
        "off.",
    )
    depart_delay_s: float = Field(
        0.0, ge=0.0, le=3600.0, description="Seconds after `depart` before it moves."
    )

    @model_validator(mode="after")
    def _consistent(self) -> TargetSpec:
        if self.behaviour is Behaviour.ROUTE and len(self.route) < 2:
            raise ValueError("behaviour 'route' needs at least two route points")
        if self.kind is TargetKind.PEDESTRIAN:
            if self.behaviour is Behaviour.ROAD:
                raise ValueError("pedestrians walk ('walk' or 'route'), they do not drive 'road'")
            if self.speed_mps > 2.0 or (self.speed_mps < 0.5 and self.behaviour is not Behaviour.STATIC):
                raise ValueError(f"pedestrian speed {self.speed_mps} m/s is outside 0.5..2")
        if self.kind is TargetKind.CAR and self.behaviour is Behaviour.WALK:
            raise ValueError("cars drive ('road' or 'route'), they do not 'walk'")
        if any(not 0 <= c <= 255 for c in self.colour):
            raise ValueError(f"colour {self.colour} must be three values 0..255")
        return self

    @property
    def size(self) -> tuple[float, float, float]:
        if self.size_m is not None:
            return self.size_m
        return (4.5, 1.8, 1.5) if self.kind is TargetKind.CAR else (0.5, 0.5, 1.75)


class WorldSpec(_Model):
    size_m: float = Field(400.0, ge=100.0, le=2000.0, description="Side of the square city, m.")
    block_m: float = Field(80.0, ge=40.0, le=200.0, description="Road spacing, m.")
    road_width_m: float = Field(8.0, ge=4.0, le=20.0)
    sidewalk_m: float = Field(3.0, ge=1.0, le=8.0)
    texture_res_m: float = Field(0.15, ge=0.05, le=1.0, description="Ground texture resolution, m per pixel.")
    street_trees: bool = Field(True, description="Trees along the sidewalks, crowns over the road edge.")
    parked_cars: int = Field(12, ge=0, le=200, description="Static cars in parking lots and along kerbs.")


class LightingSpec(_Model):
    time_of_day_h: float = Field(12.0, ge=5.0, le=20.0, description="Local solar time, h.")
    haze_visibility_m: float = Field(
        0.0, ge=0.0, description="Distance at which haze hides 63 %, m (0: clear)."
    )


class CameraConfig(_Model):
    width: int = Field(640, ge=64, le=4096)
    height: int = Field(480, ge=48, le=4096)
    fov_deg: float = Field(80.0, gt=10.0, lt=150.0, description="Horizontal field of view, deg.")
    rate_hz: float = Field(30.0, gt=0.0, le=240.0, description="Frame rate, Hz of sim time.")
    pitch_deg: float = Field(-60.0, ge=-90.0, le=30.0, description="Initial gimbal pitch, deg (-90: nadir).")
    yaw_deg: float = Field(
        0.0, ge=-180.0, le=180.0, description="Initial gimbal yaw relative to the vehicle, deg."
    )
    slew_rate_dps: float = Field(90.0, gt=0.0, description="Gimbal slew rate limit, deg/s.")
    noise_std: float = Field(2.0, ge=0.0, le=50.0, description="Pixel noise, grey levels (one sigma).")
    motion_blur: bool = Field(False, description="Blur along the image motion between frames.")
    jpeg_quality: int = Field(80, ge=10, le=100, description="Quality of the JPEG twin for viewers.")


class Scenario(_Model):
    name: str = "default"
    description: str = ""
    seed: int = Field(0, ge=0)
    duration_s: float = Field(120.0, gt=0.0, description="Suggested episode length, s.")
    primary_target: str | None = Field(None, description="Target id a tracker or agent follows.")
    world: WorldSpec = Field(default_factory=WorldSpec)
    lighting: LightingSpec = Field(default_factory=LightingSpec)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    wind: WindConfig = Field(default_factory=WindConfig)
    noise: NoiseConfig = Field(default_factory=NoiseConfig)
    targets: list[TargetSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _targets_known(self) -> Scenario:
        ids = [t.id for t in self.targets]
        if len(set(ids)) != len(ids):
            raise ValueError(f"target ids must be unique, got {ids}")
        if self.primary_target is not None and self.primary_target not in ids:
            raise ValueError(f"primary_target {self.primary_target!r} is not one of the targets {ids}")
        half = self.world.size_m / 2
        for t in self.targets:
            for n, e in [t.start, *t.route]:
                if abs(n) > half or abs(e) > half:
                    raise ValueError(
                        f"target {t.id}: point ({n}, {e}) lies outside the {self.world.size_m:g} m city"
                    )
        return self


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file, field and reason."""


def builtin_names() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = BUILTIN_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ScenarioError(f"unknown scenario {name_or_path!r}; built in: {', '.join(builtin_names())}")
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '(top level)'}: {err['msg']}" for err in exc.errors()
        )
        raise ScenarioError(f"{path}: {problems}") from None
