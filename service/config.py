"""The SITL process's configuration: one typed object, filled from a TOML file,
environment variables (`SKYTRACK_...`, nested with `__`, as compose sets them)
and CLI flags, in rising order of precedence. Bad values are refused at start
with the field and the reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from skytrack.ground.zenoh_io import DEFAULT_ENDPOINT, ZenohConfig
from skytrack.sim.config import VehicleConfig
from skytrack.sim.geometry import LocalFrame

# PX4 SITL instance N's ports are these plus N (PX4's rcS and px4-rc.mavlink; the ground station's remote
# port, 14550, stays: one QGroundControl hears every vehicle). TCP is this project's own.
INSTANCE_PORTS = {
    "gcs_local_port": 18570,
    "api_port": 14540,
    "api_local_port": 14580,
    "onboard_port": 14030,
    "onboard_local_port": 14280,
    "tcp_port": 5760,
}
INSTANCE_SPACING_M = 5.0  # instances spawn this far apart (east)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MavlinkConfig(_Model):
    """Links laid out as PX4 SITL lays them out (see service/links.py)."""

    system_id: int | None = Field(
        None,
        ge=1,
        le=250,
        description="MAVLink system id of the vehicle (unset: the MAV_SYS_ID parameter's; given, it is "
        "saved as MAV_SYS_ID).",
    )
    target_host: str = Field(
        "127.0.0.1", description="Host the UDP links send to (ground station, offboard API)."
    )
    bind_host: str = Field(
        "127.0.0.1",
        description="Address the MAVLink ports bind to: 127.0.0.1 keeps them on this machine; 0.0.0.0 opens "
        "them "
        "to every network the machine is on (the container images set it).",
    )
    gcs_port: int = Field(14550, ge=1, le=65535, description="Ground-station port the SITL sends to.")
    gcs_local_port: int = Field(18570, ge=1, le=65535, description="Local port of the ground-station link.")
    api_port: int = Field(14540, ge=1, le=65535, description="Offboard-API port the SITL sends to (MAVSDK).")
    api_local_port: int = Field(14580, ge=1, le=65535, description="Local port of the offboard-API link.")
    onboard_port: int = Field(
        14030, ge=1, le=65535, description="Onboard-payload port the SITL sends to (companion computer)."
    )
    onboard_local_port: int = Field(
        14280, ge=1, le=65535, description="Local port of the onboard-payload link."
    )
    tcp_port: int = Field(5760, ge=0, le=65535, description="TCP server port (0: no TCP server).")
    signing_key: Path | None = Field(
        None,
        description="MAVLink 2 signing key file (64 hex characters; make one with `skytrack signing-key "
        "FILE`): every message sent is signed, and only signed ones are acted on. SETUP_SIGNING from "
        "this machine writes its new key here.",
    )


class TelemetryConfig(_Model):
    """Default stream rates in Hz (0 disables); SET_MESSAGE_INTERVAL changes them at run time."""

    heartbeat_hz: float = Field(1.0, ge=0)
    sys_status_hz: float = Field(2.0, ge=0)
    extended_sys_state_hz: float = Field(5.0, ge=0)
    attitude_hz: float = Field(20.0, ge=0)
    attitude_quaternion_hz: float = Field(20.0, ge=0)
    local_position_hz: float = Field(30.0, ge=0)
    global_position_hz: float = Field(30.0, ge=0)
    gps_raw_hz: float = Field(5.0, ge=0)
    home_position_hz: float = Field(0.5, ge=0)
    battery_status_hz: float = Field(1.0, ge=0)
    vfr_hud_hz: float = Field(4.0, ge=0)
    altitude_hz: float = Field(10.0, ge=0)
    mission_current_hz: float = Field(1.0, ge=0)
    gimbal_hz: float = Field(10.0, ge=0, description="GIMBAL_DEVICE_ATTITUDE_STATUS rate.")


class SitlConfig(BaseSettings):
    """Everything `skytrack sitl` needs."""

    model_config = SettingsConfigDict(
        env_prefix="SKYTRACK_", env_nested_delimiter="__", extra="forbid", toml_file=None
    )

    seed: int = Field(
        0,
        ge=0,
        description="Seeds gusts, sensor noise and the targets' choices (the scenario's seed makes the "
        "city).",
    )
    speed: float = Field(
        1.0, gt=0, le=1000, description="Real-time factor: 2 runs twice as fast as the wall clock."
    )
    autopilot_rate_hz: float = Field(
        250.0, gt=0, description="Autopilot (control loop) rate; must divide the physics rate."
    )
    run_dir: Path = Field(Path("runs"), description="Folder for flight logs (.tlog).")
    params_file: Path | None = Field(
        Path("runs/params.json"), description="Where parameters persist across restarts (none: not saved)."
    )
    reset_params: bool = Field(
        False,
        description="If the parameter file cannot be read, start from its backup (else the defaults) instead "
        "of stopping.",
    )
    scenario: str = Field("car-turns", description="Built-in scenario name or path of a scenario TOML file.")
    camera: bool = Field(True, description="Render the gimbal camera and publish it on Zenoh.")
    video: bool = Field(
        False,
        description="Also stream the camera as RTP/H.264 over UDP, as PX4's SITL streams it to "
        "QGroundControl (needs the video extra: PyAV).",
    )
    video_target: str = Field(
        "127.0.0.1:5600",
        pattern=r"^[^:\s]+:[0-9]{1,5}$",
        description="HOST:PORT the video goes to (QGroundControl listens on UDP 5600).",
    )
    world_rate_hz: float = Field(
        50.0, gt=0, description="Rate the targets and the gimbal move at; must divide the physics rate."
    )
    instance: int = Field(
        0,
        ge=0,
        le=249,
        description="PX4 SITL's instance number (-i N): system id N+1, every port moved by N as PX4 moves "
        "them, Zenoh on 7447+N with vehicle name vehicle<N+1>, home 5 m east per instance, logs and "
        "parameters in <run-dir>/<N>; settings given explicitly win.",
    )
    vehicle_name: str = Field(
        "vehicle1", pattern=r"^[A-Za-z0-9_-]+$", description="<vehicle> in the Zenoh keys."
    )
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    zenoh: ZenohConfig = Field(default_factory=lambda: ZenohConfig(listen=[DEFAULT_ENDPOINT]))
    mavlink: MavlinkConfig = Field(default_factory=MavlinkConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)

    @model_validator(mode="before")
    @classmethod
    def _instance_layout(cls, data: Any) -> Any:
        """Instance N's defaults, for whatever the file, the environment and the flags left unset."""
        if not isinstance(data, dict):
            return data
        try:
            n = int(data.get("instance", 0) or 0)
        except (TypeError, ValueError):
            return data  # the field's own validation says what is wrong
        if n <= 0:
            return data
        data = dict(data)
        mav = dict(data.get("mavlink") or {})
        for key, value in INSTANCE_PORTS.items():
            mav.setdefault(key, value + n)
        mav.setdefault("system_id", n + 1)
        data["mavlink"] = mav
        zenoh = data.get("zenoh")
        if zenoh is None:
            data["zenoh"] = {"listen": [f"tcp/127.0.0.1:{7447 + n}"]}
        data.setdefault("vehicle_name", f"vehicle{n + 1}")
        data.setdefault("video_target", f"127.0.0.1:{5600 + n}")
        # spawned apart on the map as PX4's multi-vehicle SITL spawns them: each its own home and local
        # origin (every instance simulates its own world, laid out around that origin)
        vehicle = dict(data.get("vehicle") or {})
        if "home_lon_deg" not in vehicle:
            fields = VehicleConfig.model_fields
            lat = float(vehicle.get("home_lat_deg", fields["home_lat_deg"].default))
            lon = float(fields["home_lon_deg"].default)
            vehicle["home_lon_deg"] = LocalFrame(lat, lon, 0.0).to_global(0.0, INSTANCE_SPACING_M * n, 0.0)[1]
        data["vehicle"] = vehicle
        data.setdefault("params_file", Path(data.get("run_dir", "runs")) / str(n) / "params.json")
        return data

    @property
    def log_dir(self) -> Path:
        """Where the flight logs go: the run directory, or its <N> folder for instance N > 0."""
        return self.run_dir / str(self.instance) if self.instance else self.run_dir

    @model_validator(mode="after")
    def _rates_divide(self) -> SitlConfig:
        for name in ("autopilot_rate_hz", "world_rate_hz"):
            ratio = self.vehicle.physics_rate_hz / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(
                    f"{name}={getattr(self, name)} must divide "
                    f"vehicle.physics_rate_hz={self.vehicle.physics_rate_hz}"
                )
        return self

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        toml = settings_cls.model_config.get("toml_file")
        sources: tuple[PydanticBaseSettingsSource, ...] = (init_settings, env_settings)
        if toml:
            sources += (TomlConfigSettingsSource(settings_cls, toml_file=toml),)
        return sources

    @classmethod
    def load(cls, toml_file: Path | None = None, **overrides: Any) -> SitlConfig:
        """TOML < environment < explicit overrides (CLI flags); None overrides are skipped."""
        if toml_file is not None and not toml_file.is_file():
            raise FileNotFoundError(f"config file {toml_file} does not exist")

        # the same class with the TOML file as a source (named alike, for readable errors)
        from_file = type(
            cls.__name__,
            (cls,),
            {"model_config": SettingsConfigDict(**{**cls.model_config, "toml_file": toml_file})},
        )

        nested: dict[str, Any] = {}
        for key, value in overrides.items():
            if value is None:
                continue
            node = nested
            *parents, leaf = key.split("__")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = value
        return cls.model_validate(from_file(**nested).model_dump())
