#!/usr/bin/env python3
"""Take off, fly a square with offboard velocity setpoints, land: the SITL's demonstration.

The flow of MAVSDK's `offboard_velocity_ned.py` and `takeoff_and_land.py`:
connect, wait for health, arm, take off, send one setpoint before starting
offboard, fly two legs in the NED frame and two in the body frame, stop
offboard (the vehicle holds), land and wait for the automatic disarm.

    python -m skytrack.scripts.offboard_square --address udpin://0.0.0.0:14540
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from pathlib import Path

from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from skytrack.scripts.common import (
    DEFAULT_ADDRESS,
    Watch,
    add_signing_flag,
    connect,
    disconnect,
    land_and_disarm,
    print_figures,
    wait_healthy,
)


async def run(
    address: str = DEFAULT_ADDRESS,
    altitude_m: float = 10.0,
    side_m: float = 10.0,
    speed_mps: float = 2.0,
    signing_key: Path | None = None,
) -> dict:
    """Fly the square; returns the figures it measured."""
    mavsdk, drone = await connect(address, signing_key=signing_key)
    telemetry, action, offboard = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
    figures: dict[str, float | str] = {}
    try:
        await wait_healthy(telemetry)
        async with Watch(telemetry) as w:
            await action.set_takeoff_altitude(altitude_m)
            print(f"-- Takeoff altitude {await action.get_takeoff_altitude():.1f} m")
            print("-- Arming")
            await action.arm()
            print("-- Taking off")
            start = time.monotonic()
            await action.takeoff()
            figures["takeoff_s"] = await w.until(lambda s: -s.down > altitude_m - 0.3, 30, "takeoff")
            await asyncio.sleep(2.0)
            figures["takeoff_max_alt_m"] = max(-row[3] for row in w.log if row[0] >= start)

            print("-- Setting initial setpoint")
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            print("-- Starting offboard")
            try:
                await offboard.start()
            except OffboardError as error:
                print(f"Starting offboard mode failed with error code: {error._result.result}")
                raise
            await w.until(lambda s: s.flight_mode == "OFFBOARD", 5, "offboard mode")
            corners = [(w.north, w.east)]
            leg_s = side_m / speed_mps
            print(f"-- Go {side_m:.0f} m north (NED frame)")
            await offboard.set_velocity_ned(VelocityNedYaw(speed_mps, 0.0, 0.0, 0.0))
            await w.fly_for(leg_s)
            corners.append((w.north, w.east))
            print(f"-- Go {side_m:.0f} m east (NED frame)")
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, speed_mps, 0.0, 0.0))
            await w.fly_for(leg_s)
            corners.append((w.north, w.east))
            # Heading is still north: body-frame "backward" is south and "left" is west.
            print(f"-- Go {side_m:.0f} m back (body frame)")
            await offboard.set_velocity_body(VelocityBodyYawspeed(-speed_mps, 0.0, 0.0, 0.0))
            await w.fly_for(leg_s)
            corners.append((w.north, w.east))
            print(f"-- Go {side_m:.0f} m left (body frame)")
            await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, -speed_mps, 0.0, 0.0))
            await w.fly_for(leg_s)
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await w.fly_for(1.0)
            corners.append((w.north, w.east))
            ideal = [(0, 0), (side_m, 0), (side_m, side_m), (0, side_m), (0, 0)]
            ox, oy = corners[0]
            figures["corner_error_m"] = max(
                math.hypot(cx - ox - ix, cy - oy - iy) for (cx, cy), (ix, iy) in zip(corners, ideal)
            )
            print("-- Stopping offboard")
            await offboard.stop()
            await w.until(lambda s: s.flight_mode == "HOLD", 5, "hold after offboard")
            figures["mode_after_offboard"] = w.flight_mode
            figures["land_s"] = await land_and_disarm(action, w, 60)
            figures["disarmed"] = "yes"
            figures["flight_s"] = time.monotonic() - start
    finally:
        disconnect(mavsdk)
    print_figures(figures)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--address", default=DEFAULT_ADDRESS, help="MAVSDK connection URL")
    parser.add_argument("--altitude", type=float, default=10.0, help="takeoff altitude, m")
    parser.add_argument("--side", type=float, default=10.0, help="side of the square, m")
    parser.add_argument("--speed", type=float, default=2.0, help="speed along each side, m/s")
    add_signing_flag(parser)
    args = parser.parse_args()
    asyncio.run(run(args.address, args.altitude, args.side, args.speed, signing_key=args.signing_key))


if __name__ == "__main__":
    main()
