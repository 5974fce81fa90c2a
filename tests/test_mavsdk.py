"""MAVSDK 4.x (the native binding) flies `skytrack sitl` over loopback, as it flies PX4 SITL.

The flow of MAVSDK's own takeoff_and_land and offboard_velocity_ned examples,
on PX4's offboard-API link (its own free port here, so that test runs can share a machine): connect, health
all-ok, arm, take
off, offboard velocity in NED and body frame, stop offboard -> Hold, land,
auto-disarm. The script is the one the README's demo runs.
"""

from __future__ import annotations

import asyncio

from skytrack.scripts.offboard_square import run as fly_square


def _api(sitl) -> str:
    """Where MAVSDK listens: the SITL's offboard-API link sends there (PX4's 14540, a free port here)."""
    return f"udpin://127.0.0.1:{sitl.api_port}"


def test_mavsdk_takeoff_offboard_square_land(sitl_process):
    sitl = sitl_process(speed=1.0)
    figures = asyncio.run(
        asyncio.wait_for(fly_square(_api(sitl), side_m=6.0, speed_mps=2.0, altitude_m=5.0), 150)
    )
    assert figures["mode_after_offboard"] == "HOLD"
    assert figures["disarmed"] == "yes"
    assert figures["takeoff_max_alt_m"] < 5.0 + 0.5
    assert figures["corner_error_m"] < 1.5  # velocity legs timed by the vehicle's clock
    assert sitl.stop() == 0
    assert sitl.tlogs()


def test_mavsdk_mission_script_flies_the_box_and_returns_home(sitl_process):
    from skytrack.scripts.mission import run as fly_mission

    sitl = sitl_process(speed=2.0)
    figures = asyncio.run(
        asyncio.wait_for(fly_mission(_api(sitl), altitude_m=10.0, side_m=20.0, speed_mps=5.0), 240)
    )
    assert figures["finished"] == "yes"
    assert figures["disarmed"] == "yes"
    assert figures["home_error_m"] < 3.0
    assert sitl.stop() == 0


def test_mavsdk_takeoff_hover_script(sitl_process):
    from skytrack.scripts.takeoff_hover import run as takeoff_hover

    sitl = sitl_process(speed=2.0)
    figures = asyncio.run(asyncio.wait_for(takeoff_hover(_api(sitl), altitude_m=8.0, hover_s=5.0), 150))
    assert figures["hover_drift_m"] < 0.3 and abs(figures["altitude_m"] - 8.0) < 0.3
    assert figures["disarmed"] == "yes"
