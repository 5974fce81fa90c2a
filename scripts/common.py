"""What every MAVSDK user script here does first: connect, find the autopilot, wait for health.

Written against MAVSDK-Python 4.x (`mavsdk.asyncio`, the native binding, no
mavsdk_server), following the flow of MAVSDK's own examples.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from skytrack.scripts.signing_relay import SigningRelay, read_key

DEFAULT_ADDRESS = "udpin://0.0.0.0:14540"
_relays: dict[int, SigningRelay] = {}  # id(Mavsdk) -> the signing relay it talks through


async def connect(
    address: str = DEFAULT_ADDRESS, timeout_s: float = 30.0, signing_key: Path | None = None
) -> tuple[Mavsdk, System]:
    """Open `address` and return the first autopilot that shows up there. With `signing_key` (a key file)
    MAVSDK talks through a signing relay (scripts/signing_relay.py); `disconnect` closes both."""
    relay = SigningRelay(address, read_key(signing_key)).start() if signing_key is not None else None
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    if relay is not None:
        _relays[id(mavsdk)] = relay
    await mavsdk.add_any_connection(relay.client_url if relay else address)
    print(f"Waiting for a drone on {address}{' (signed)' if relay else ''} ...")
    drone = await mavsdk.first_autopilot(timeout_s)
    if drone is None:
        disconnect(mavsdk)
        raise TimeoutError(f"no autopilot answered on {address} within {timeout_s:.0f} s")
    print(f"-- Connected to system {await drone.get_system_id()}")
    return mavsdk, drone


def disconnect(mavsdk: Mavsdk) -> None:
    mavsdk.destroy()
    relay = _relays.pop(id(mavsdk), None)
    if relay is not None:
        relay.close()


def add_signing_flag(parser) -> None:
    parser.add_argument(
        "--signing-key", type=Path, default=None, help="MAVLink 2 signing key file of the vehicle (64 hex)"
    )


async def wait_healthy(telemetry: TelemetryAsync, timeout_s: float = 30.0) -> None:
    print("Waiting for global position estimate and home position ...")

    async def _wait() -> None:
        async for ok in telemetry.subscribe_health_all_ok():
            if ok:
                return

    await asyncio.wait_for(_wait(), timeout_s)
    print("-- Health all OK")


@dataclass
class Watch:
    """The latest telemetry, kept fresh by background subscriptions."""

    telemetry: TelemetryAsync
    north: float = 0.0
    east: float = 0.0
    down: float = 0.0
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    armed: bool = False
    in_air: bool = False
    flight_mode: str = "UNKNOWN"
    vehicle_time_s: float = 0.0  # the autopilot's clock (ATTITUDE's time since boot); 0 until it reports
    log: list[tuple[float, float, float, float, float]] = field(default_factory=list)  # t, n, e, d, vn
    _tasks: list[asyncio.Task] = field(default_factory=list)

    async def __aenter__(self) -> Watch:
        t = self.telemetry
        self._tasks = [
            asyncio.create_task(self._follow(t.subscribe_position_velocity_ned(), self._on_pv)),
            asyncio.create_task(self._follow(t.subscribe_armed(), lambda v: setattr(self, "armed", v))),
            asyncio.create_task(self._follow(t.subscribe_in_air(), lambda v: setattr(self, "in_air", v))),
            asyncio.create_task(
                self._follow(t.subscribe_flight_mode(), lambda v: setattr(self, "flight_mode", v.name))
            ),
            asyncio.create_task(self._follow(t.subscribe_attitude_euler(), self._on_attitude)),
        ]
        await asyncio.sleep(0.5)
        return self

    async def __aexit__(self, *exc: object) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    @staticmethod
    async def _follow(gen, on_value) -> None:
        async for value in gen:
            on_value(value)

    def _on_attitude(self, euler) -> None:
        self.yaw_deg = euler.yaw_deg
        self.vehicle_time_s = euler.timestamp_us / 1e6

    async def fly_for(self, seconds: float) -> None:
        """Let `seconds` pass on the vehicle's clock (a simulator slower than real time flies its legs
        whole); on the wall clock when the autopilot stamps no time."""
        if self.vehicle_time_s <= 0:
            await asyncio.sleep(seconds)
            return
        end = self.vehicle_time_s + seconds
        while self.vehicle_time_s < end:
            await asyncio.sleep(0.01)

    def _on_pv(self, pv) -> None:
        p, v = pv.position, pv.velocity
        self.north, self.east, self.down = p.north_m, p.east_m, p.down_m
        self.vel = (v.north_m_s, v.east_m_s, v.down_m_s)
        self.log.append((time.monotonic(), p.north_m, p.east_m, p.down_m, v.north_m_s))

    async def until(self, condition, timeout_s: float, what: str) -> float:
        """Wait until condition(self) holds; returns the seconds it took."""
        start, vehicle_start = time.monotonic(), self.vehicle_time_s
        while not condition(self):
            if time.monotonic() - start > timeout_s:
                raise TimeoutError(
                    f"{what} did not happen within {timeout_s:.0f} s; then: {0.0 - self.down:.1f} m up, "
                    f"{self.flight_mode}, armed {self.armed}, in air {self.in_air}, "
                    f"{self.vehicle_time_s - vehicle_start:.1f} s passed on the vehicle's clock"
                )
            await asyncio.sleep(0.05)
        return time.monotonic() - start


async def take_off(action, watch: Watch, altitude_m: float, tolerance_m: float = 0.3) -> float:
    """Arm and take off to `altitude_m`; returns the seconds until it is there, then waits for the hover
    (Hold)."""
    await action.set_takeoff_altitude(altitude_m)
    print("-- Arming")
    await action.arm()
    print(f"-- Taking off to {altitude_m:.0f} m")
    await action.takeoff()
    took = await watch.until(lambda s: -s.down > altitude_m - tolerance_m, 60, "takeoff")
    await watch.until(lambda s: s.flight_mode == "HOLD", 10, "Hold after takeoff")
    return took


async def land_and_disarm(action, watch: Watch, timeout_s: float = 90.0) -> float:
    """Land and wait for the automatic disarm; returns the seconds until touchdown."""
    print("-- Landing")
    await action.land()
    took = await watch.until(lambda s: not s.in_air, timeout_s, "landing")
    await watch.until(lambda s: not s.armed, 10, "auto-disarm")
    return took


def print_figures(figures: dict) -> None:
    print(
        "-- Figures: "
        + ", ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in figures.items())
    )
