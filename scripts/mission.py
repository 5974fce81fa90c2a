#!/usr/bin/env python3
"""Upload and fly a mission, then return to launch: MAVSDK's `mission.py` example with figures.

A box of waypoints around home at a set altitude, flown in MISSION mode; the
script prints the progress the autopilot reports (MISSION_CURRENT /
MISSION_ITEM_REACHED through MAVSDK's mission plugin), then commands RTL and
waits for the landing and the automatic disarm.

    python -m skytrack.scripts.mission --altitude 15 --side 30
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from pathlib import Path

from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from skytrack.scripts.common import (
    DEFAULT_ADDRESS,
    Watch,
    add_signing_flag,
    connect,
    disconnect,
    print_figures,
    wait_healthy,
)

EARTH_RADIUS_M = 6_371_000.0


def _offset(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    lat = lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat_deg))))
    return lat, lon


def _item(lat: float, lon: float, altitude_m: float, speed_mps: float) -> MissionItem:
    nan = float("nan")
    return MissionItem(
        lat,
        lon,
        altitude_m,
        speed_mps,
        True,
        nan,
        nan,
        MissionItem.CameraAction.NONE,
        nan,
        nan,
        1.0,
        nan,
        nan,
        MissionItem.VehicleAction.NONE,
    )


async def run(
    address: str = DEFAULT_ADDRESS,
    altitude_m: float = 15.0,
    side_m: float = 30.0,
    speed_mps: float = 5.0,
    signing_key: Path | None = None,
) -> dict:
    """Fly the box mission and RTL; returns the figures it measured."""
    mavsdk, drone = await connect(address, signing_key=signing_key)
    telemetry, action, mission = TelemetryAsync(drone), ActionAsync(drone), MissionAsync(drone)
    figures: dict[str, float | str] = {}
    try:
        await wait_healthy(telemetry)
        async for home in telemetry.subscribe_home():
            break
        corners = [(side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]
        items = [
            _item(*_offset(home.latitude_deg, home.longitude_deg, n, e), altitude_m, speed_mps)
            for n, e in corners
        ]
        print(f"-- Uploading a {len(items)}-waypoint mission ({side_m:.0f} m box at {altitude_m:.0f} m)")
        await mission.set_return_to_launch_after_mission(False)
        await mission.upload_mission(MissionPlan(items))
        async with Watch(telemetry) as w:
            print("-- Arming")
            await action.arm()
            print("-- Starting mission")
            start = time.monotonic()
            await mission.start_mission()
            async for progress in mission.subscribe_mission_progress():
                print(f"   mission progress: {progress.current}/{progress.total}")
                if progress.current == progress.total:
                    break
            figures["mission_s"] = time.monotonic() - start
            figures["finished"] = "yes" if await mission.is_mission_finished() else "no"
            print("-- Return to launch")
            await action.return_to_launch()
            figures["rtl_s"] = await w.until(lambda s: not s.in_air, 180, "landing after RTL")
            await w.until(lambda s: not s.armed, 15, "auto-disarm")
            figures["home_error_m"] = math.hypot(w.north, w.east)
            figures["disarmed"] = "yes"
    finally:
        disconnect(mavsdk)
    print_figures(figures)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--address", default=DEFAULT_ADDRESS, help="MAVSDK connection URL")
    parser.add_argument("--altitude", type=float, default=15.0, help="mission altitude above home, m")
    parser.add_argument("--side", type=float, default=30.0, help="side of the box, m")
    parser.add_argument("--speed", type=float, default=5.0, help="speed between waypoints, m/s")
    add_signing_flag(parser)
    args = parser.parse_args()
    asyncio.run(run(args.address, args.altitude, args.side, args.speed, signing_key=args.signing_key))


if __name__ == "__main__":
    main()
