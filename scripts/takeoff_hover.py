#!/usr/bin/env python3
"""Take off, hover, and land (or stay up): MAVSDK's `takeoff_and_land.py` with figures.

python -m skytrack.scripts.takeoff_hover --altitude 20 --hover 10
# leave it hovering for the next script:
    python -m skytrack.scripts.takeoff_hover --altitude 20 --hover 2 --no-land
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from pathlib import Path

from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from skytrack.scripts.common import (
    DEFAULT_ADDRESS,
    Watch,
    add_signing_flag,
    connect,
    disconnect,
    land_and_disarm,
    print_figures,
    take_off,
    wait_healthy,
)


async def run(
    address: str = DEFAULT_ADDRESS,
    altitude_m: float = 10.0,
    hover_s: float = 10.0,
    land: bool = True,
    signing_key: Path | None = None,
) -> dict:
    """Fly it; returns the figures it measured (takeoff time, worst hover drift, landing time)."""
    mavsdk, drone = await connect(address, signing_key=signing_key)
    telemetry, action = TelemetryAsync(drone), ActionAsync(drone)
    figures: dict[str, float | str] = {}
    try:
        await wait_healthy(telemetry)
        async with Watch(telemetry) as w:
            figures["takeoff_s"] = await take_off(action, w, altitude_m)
            await asyncio.sleep(2.0)  # settle
            print(f"-- Hovering {hover_s:.0f} s")
            n0, e0, d0 = w.north, w.east, w.down
            start = time.monotonic()
            drift = 0.0
            while time.monotonic() - start < hover_s:
                await asyncio.sleep(0.1)
                drift = max(drift, math.dist((w.north, w.east, w.down), (n0, e0, d0)))
            figures["hover_drift_m"] = drift
            figures["altitude_m"] = -w.down
            if land:
                figures["land_s"] = await land_and_disarm(action, w)
                figures["disarmed"] = "yes"
    finally:
        disconnect(mavsdk)
    print_figures(figures)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--address", default=DEFAULT_ADDRESS, help="MAVSDK connection URL")
    parser.add_argument("--altitude", type=float, default=10.0, help="takeoff altitude, m")
    parser.add_argument("--hover", type=float, default=10.0, help="seconds to hover")
    parser.add_argument(
        "--no-land", dest="land", action="store_false", help="stay in the air (Hold) at the end"
    )
    add_signing_flag(parser)
    args = parser.parse_args()
    asyncio.run(run(args.address, args.altitude, args.hover, args.land, signing_key=args.signing_key))


if __name__ == "__main__":
    main()
