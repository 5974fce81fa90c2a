#!/usr/bin/env python3
"""Fly several vehicles at once: each takes off to its own height, hovers and lands, all concurrently.

Start the vehicles as PX4 SITL's instances (`skytrack sitl -i 0`, `-i 1`, `-i 2`); instance N's offboard
API sends to 14540+N, so:

python -m skytrack.scripts.fleet --vehicles 3 --altitude 10 --hover 10
python -m skytrack.scripts.fleet --address udpin://0.0.0.0:14541 --address udpin://0.0.0.0:14542

With `--track SECONDS` each vehicle's companion computer tracks its own target instead of the hover
(`skytrack agent --auto-acquire car` beside every instance: docker/compose.fleet.yaml), and the script
reports, per vehicle, how much of the time its agent tracked:

python -m skytrack.scripts.fleet --vehicles 3 --altitude 20 --track 60
"""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from skytrack.scripts import takeoff_hover, track
from skytrack.scripts.common import add_signing_flag

API_PORT = 14540  # instance N's offboard API sends to API_PORT + N


def addresses_for(vehicles: int) -> list[str]:
    return [f"udpin://0.0.0.0:{API_PORT + n}" for n in range(vehicles)]


async def _together(fly, addresses: list[str], altitude_m: float, spacing_m: float) -> list[dict]:
    """fly(address, altitude) for every vehicle at once, each `spacing_m` higher than the one before (apart
    in height as well as on the map); each vehicle's figures, in the order of `addresses`."""
    flights = (fly(address, altitude_m + i * spacing_m) for i, address in enumerate(addresses))
    return list(await asyncio.gather(*flights))


async def run(
    addresses: list[str],
    altitude_m: float = 10.0,
    hover_s: float = 5.0,
    spacing_m: float = 3.0,
    signing_key: Path | None = None,
) -> list[dict]:
    """Each vehicle takes off, hovers `hover_s` and lands."""

    def fly(address: str, altitude: float):
        return takeoff_hover.run(address, altitude, hover_s, signing_key=signing_key)

    return await _together(fly, addresses, altitude_m, spacing_m)


async def run_tracking(
    addresses: list[str],
    altitude_m: float = 20.0,
    seconds: float = 60.0,
    spacing_m: float = 3.0,
    signing_key: Path | None = None,
) -> list[dict]:
    """Each vehicle up to its height, then its agent picks and follows its own target for `seconds`, then
    all land (figures: tracked_fraction, ...)."""

    def fly(address: str, altitude: float):
        return track.run(address, altitude_m=altitude, seconds=seconds, signing_key=signing_key)

    return await _together(fly, addresses, altitude_m, spacing_m)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=3, help="instances 0..N-1 on PX4's ports")
    parser.add_argument(
        "--address", action="append", help="a vehicle's MAVSDK URL (repeat; instead of --vehicles)"
    )
    parser.add_argument("--altitude", type=float, default=10.0, help="the first vehicle's altitude, m")
    parser.add_argument("--spacing", type=float, default=3.0, help="each next vehicle this much higher, m")
    parser.add_argument("--hover", type=float, default=5.0, help="seconds to hover")
    parser.add_argument(
        "--track", type=float, metavar="SECONDS", help="each vehicle's agent tracks its own target this long"
    )
    add_signing_flag(parser)
    args = parser.parse_args()
    addresses = args.address or addresses_for(args.vehicles)
    if args.track is None:
        asyncio.run(run(addresses, args.altitude, args.hover, args.spacing, signing_key=args.signing_key))
        return
    figures = asyncio.run(
        run_tracking(addresses, args.altitude, args.track, args.spacing, signing_key=args.signing_key)
    )
    for address, f in zip(addresses, figures):
        print(f"{address}: tracked {f.get('tracked_fraction', 0.0):.0%} of {f.get('tracked_s', 0.0):.0f} s")


if __name__ == "__main__":
    main()
