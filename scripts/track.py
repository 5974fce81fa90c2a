#!/usr/bin/env python3
"""Take off, ask the companion computer to track a target, follow it, land.

The flow of MAVSDK's examples: connect, wait for health, arm, take off and
hover; then the operator's selection (a rectangle or a point in the image,
normalised 0..1, as a ground station sends when you draw on its video) goes to
the tracking camera component with the camera plugin's `track_rectangle` /
`track_point` (MAV_CMD_CAMERA_TRACK_RECTANGLE / _POINT). The agent takes
OFFBOARD and flies; this script prints the tracking status it reports
(CAMERA_TRACKING_IMAGE_STATUS) and the vehicle's mode once a second, then
stops tracking, waits for the agent to let go, and lands.

    python -m skytrack.scripts.track --rect 0.45,0.30,0.55,0.40 --seconds 60
    python -m skytrack.scripts.track --point 0.5,0.4 --address udpout://localhost:14580
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.camera import CameraAsync, CameraError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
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

CAMERA_COMPONENT = 100  # MAV_COMP_ID_CAMERA: where `skytrack agent` listens
TRACKING_ACTIVE = 1  # CAMERA_TRACKING_STATUS_FLAGS_ACTIVE


@dataclass
class TrackingStatus:
    """The latest CAMERA_TRACKING_IMAGE_STATUS from the agent, and a count of active ones."""

    status: int = 0
    centre: tuple[float, float] | None = None
    reports: int = 0
    active: int = 0
    log: list[tuple[float, int]] = field(default_factory=list)

    def on_message(self, message) -> None:
        if message.component_id != CAMERA_COMPONENT:  # any system id: each link is one vehicle's (-i N)
            return
        fields = json.loads(message.fields_json)
        self.status = int(fields["tracking_status"])
        self.reports += 1
        self.active += self.status == TRACKING_ACTIVE
        self.centre = (fields["point_x"], fields["point_y"]) if self.status == TRACKING_ACTIVE else None
        self.log.append((time.monotonic(), self.status))


async def run(
    address: str = DEFAULT_ADDRESS,
    rect: tuple[float, float, float, float] | Callable[[], tuple[float, float, float, float]] | None = None,
    point: tuple[float, float] | None = None,
    radius: float = 0.05,
    altitude_m: float = 20.0,
    seconds: float = 60.0,
    land: bool = True,
    signing_key: Path | None = None,
) -> dict:
    """Fly the tracking flight; returns the figures it measured. Without a rect or a point the agent picks
    its target itself (`skytrack agent --auto-acquire car`) once the vehicle hovers. `rect` may be a function
    that draws it: it is called at the moment of selection, on the hovering vehicle's view (a box drawn
    before the connection and the take-off is seconds stale when the target moves)."""
    if rect is not None and point is not None:
        raise ValueError("give a rect or a point, not both")
    mavsdk, drone = await connect(address, signing_key=signing_key)
    telemetry, action, camera = TelemetryAsync(drone), ActionAsync(drone), CameraAsync(drone)
    direct = MavlinkDirectAsync(drone)
    status = TrackingStatus()
    figures: dict[str, float | str] = {}

    async def follow_status() -> None:
        async for message in direct.subscribe_message("CAMERA_TRACKING_IMAGE_STATUS"):
            status.on_message(message)

    status_task = asyncio.create_task(follow_status())
    try:
        await wait_healthy(telemetry)
        async with Watch(telemetry) as w:
            async for airborne in telemetry.subscribe_in_air():
                break
            if not airborne:
                figures["takeoff_s"] = await take_off(action, w, altitude_m, tolerance_m=0.5)
            await asyncio.sleep(1.0)
            if rect is not None:
                drawn = rect() if callable(rect) else rect
                print("-- Asking the camera to track rectangle (%.3f, %.3f)-(%.3f, %.3f)" % drawn)
                await camera.track_rectangle(CAMERA_COMPONENT, *drawn)
            elif point is not None:
                print("-- Asking the camera to track point (%.3f, %.3f) radius %.3f" % (*point, radius))
                await camera.track_point(CAMERA_COMPONENT, point[0], point[1], radius)
            else:
                print("-- Waiting for the agent to pick its target (auto-acquire)")
            wait_s = 10 if rect or point else 30  # picking its own target takes the agent a detection
            figures["offboard_s"] = await w.until(
                lambda s: s.flight_mode == "OFFBOARD", wait_s, "the agent taking OFFBOARD"
            )
            print("-- The agent flies (OFFBOARD)")
            start = time.monotonic()
            first_active = status.active
            reports_start = status.reports
            while time.monotonic() - start < seconds:
                await asyncio.sleep(1.0)
                where = "target at (%.2f, %.2f)" % status.centre if status.centre else "target not tracked"
                print(
                    f"   t={time.monotonic() - start:5.1f} s  mode {w.flight_mode:<9} {where}  "
                    f"N {w.north:7.1f} E {w.east:7.1f} alt {-w.down:5.1f} m"
                )
                if w.flight_mode != "OFFBOARD":
                    print(
                        f"-- The vehicle left OFFBOARD ({w.flight_mode}): the pilot or a failsafe took over"
                    )
                    break
            reports = status.reports - reports_start
            figures["tracked_fraction"] = (status.active - first_active) / reports if reports else 0.0
            figures["tracked_s"] = time.monotonic() - start
            print("-- Stop tracking")
            try:
                await camera.track_stop(CAMERA_COMPONENT)
            except CameraError as error:  # the agent is gone: nothing to stop
                print(f"-- Stop tracking failed: {error}")
            if land:
                figures["land_s"] = await land_and_disarm(action, w)
    finally:
        status_task.cancel()
        await asyncio.gather(status_task, return_exceptions=True)
        disconnect(mavsdk)
    print_figures(figures)
    return figures


def _floats(text: str, n: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) != n or not all(0.0 <= v <= 1.0 for v in values):
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers in 0..1, got {text!r}")
    return values


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--address", default=DEFAULT_ADDRESS, help="MAVSDK connection URL")
    target = parser.add_mutually_exclusive_group()  # neither: the agent picks the target (--auto-acquire)
    target.add_argument(
        "--rect", type=lambda t: _floats(t, 4), help="x0,y0,x1,y1 of the target in the image, 0..1"
    )
    target.add_argument("--point", type=lambda t: _floats(t, 2), help="x,y of the target in the image, 0..1")
    parser.add_argument("--radius", type=float, default=0.05, help="with --point: half the box side, 0..0.5")
    parser.add_argument("--altitude", type=float, default=20.0, help="takeoff altitude, m")
    parser.add_argument("--seconds", type=float, default=60.0, help="how long to follow")
    parser.add_argument(
        "--no-land", dest="land", action="store_false", help="stay in the air (Hold) at the end"
    )
    add_signing_flag(parser)
    args = parser.parse_args()
    asyncio.run(
        run(
            args.address,
            args.rect,
            args.point,
            args.radius,
            args.altitude,
            args.seconds,
            args.land,
            signing_key=args.signing_key,
        )
    )


if __name__ == "__main__":
    main()
