"""Configuration of the simulated vehicle, its environment and its sensors.

Every knob is declared once here with its unit and meaning; the SITL's process
configuration (`service.config.SitlConfig`) nests these models, so the same
fields are reachable from CLI flags, a TOML file and environment variables.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class WindConfig(_Model):
    """Steady wind plus gusts (a first-order Gauss-Markov process per axis)."""

    north_mps: float = Field(0.0, description="Steady wind blowing towards north, m/s.")
    east_mps: float = Field(0.0, description="Steady wind blowing towards east, m/s.")
    down_mps: float = Field(0.0, description="Steady wind blowing downwards, m/s.")
    gust_std_mps: float = Field(
        0.0, ge=0.0, description="Standard deviation of the gust speed on each axis, m/s."
    )
    gust_time_constant_s: float = Field(2.0, gt=0.0, description="Correlation time of the gusts, s.")


class BatteryConfig(_Model):
    """A LiPo pack that drains with the motors' electrical power."""

    cells: int = Field(3, ge=1, le=12, description="Cells in series.")
    capacity_mah: float = Field(5000.0, gt=0.0, description="Capacity, mAh.")
    initial_charge: float = Field(1.0, ge=0.0, le=1.0, description="State of charge at start, 0..1.")
    internal_resistance_ohm: float = Field(
        0.02, ge=0.0, description="Pack resistance that makes the voltage sag under load, ohm."
    )
    drive_efficiency: float = Field(
        0.75, gt=0.0, le=1.0, description="Shaft power over electrical power of ESC + motor."
    )
    avionics_current_a: float = Field(0.5, ge=0.0, description="Draw of everything but the motors, A.")


class NoiseConfig(_Model):
    """White noise on the state estimate the autopilot flies on (one standard deviation)."""

    position_m: float = Field(0.005, ge=0.0, description="Position noise, m.")
    velocity_mps: float = Field(0.01, ge=0.0, description="Velocity noise, m/s.")
    attitude_rad: float = Field(0.001, ge=0.0, description="Roll, pitch and yaw noise, rad.")
    gyro_rps: float = Field(0.005, ge=0.0, description="Body-rate noise, rad/s.")


class VehicleConfig(_Model):
    """The F450 quadcopter and where it starts."""

    physics_rate_hz: float = Field(250.0, gt=0.0, description="JSBSim integration rate, Hz.")
    home_lat_deg: float = Field(47.397742, ge=-89.0, le=89.0, description="Home latitude, deg.")
    home_lon_deg: float = Field(8.545594, ge=-180.0, le=180.0, description="Home longitude, deg.")
    home_alt_m: float = Field(488.0, description="Ground elevation at home, m above MSL.")
    home_heading_deg: float = Field(0.0, description="Heading the vehicle starts with, deg.")
    start_north_m: float = Field(
        0.0, ge=-5000.0, le=5000.0, description="Where it stands at start, m north of home."
    )
    start_east_m: float = Field(
        0.0, ge=-5000.0, le=5000.0, description="Where it stands at start, m east of home."
    )
    start_altitude_m: float = Field(
        0.0,
        ge=0.0,
        le=500.0,
        description="Height above the ground it starts at, m. Above zero it starts in the air, motors "
        "spinning and the "
        "autopilot armed and holding (a simulation set-up, as a training reset's; PX4 always starts landed).",
    )
    wind: WindConfig = Field(default_factory=WindConfig)
    battery: BatteryConfig = Field(default_factory=BatteryConfig)
    noise: NoiseConfig = Field(default_factory=NoiseConfig)

    @model_validator(mode="after")
    def _whole_microsecond_step(self) -> VehicleConfig:
        step_us = 1e6 / self.physics_rate_hz
        if abs(step_us - round(step_us)) > 1e-9:
            raise ValueError(
                f"physics_rate_hz={self.physics_rate_hz} must divide 1e6 us into whole steps "
                "(for example 200, 250, 400, 500 or 1000)"
            )
        return self
