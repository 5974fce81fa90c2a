"""Control quality of the cascaded controllers on JSBSim's F450, in lockstep.

Each figure is asserted with a margin against the issue's goal; the measured
values print with -s.
"""

from __future__ import annotations

import math

from skytrack.service.autopilot import OffboardFrame, OffboardSetpoint
from skytrack.service.modes import FlightMode
from tests.conftest import lockstep_sitl


def _takeoff(sim, altitude: float = 10.0) -> list[tuple[float, float]]:
    sim.params.set("MIS_TAKEOFF_ALT", altitude)
    ap = sim.autopilot
    assert ap.arm() == 0
    assert ap.takeoff() == 0
    trace = []
    for _ in range(int(15 * 250)):
        sim.step()
        trace.append((sim.time_s, -sim.vehicle.state().position[2]))
    return trace


def test_takeoff_to_10m_fast_without_overshoot():
    sim = lockstep_sitl()
    trace = _takeoff(sim, 10.0)
    reached = next(t for t, h in trace if h >= 10.0 - 0.2)
    overshoot = max(h for _, h in trace) - 10.0
    print(f"takeoff to 10 m: within 0.2 m after {reached:.2f} s, overshoot {overshoot:.3f} m")
    assert reached < 10.0 * 0.9
    assert overshoot < 0.5 * 0.6
    assert sim.autopilot.mode is FlightMode.HOLD


def test_hover_holds_position_without_wind():
    sim = lockstep_sitl()
    _takeoff(sim, 10.0)
    hold = sim.autopilot._hold
    worst = 0.0
    for _ in range(20 * 250):
        sim.step()
        p = sim.vehicle.state().position
        worst = max(worst, math.dist(p, hold))
    print(f"hover for 20 s: worst 3D deviation {worst:.3f} m")
    assert worst < 0.2 * 0.5


def test_velocity_step_response():
    sim = lockstep_sitl()
    _takeoff(sim, 10.0)
    ap = sim.autopilot
    sp = OffboardSetpoint(OffboardFrame.LOCAL_NED, velocity=(2.0, 0.0, 0.0))
    ap.set_offboard_setpoint(OffboardSetpoint(OffboardFrame.LOCAL_NED, velocity=(0.0, 0.0, 0.0)))
    assert ap.set_mode(FlightMode.OFFBOARD) == 0
    t0 = sim.time_s
    trace = []
    for i in range(8 * 250):
        if i % 12 == 0:  # a 20 Hz stream, as MAVSDK sends it
            ap.set_offboard_setpoint(sp)
        sim.step()
        trace.append((sim.time_s - t0, sim.vehicle.state().velocity[0]))
    t90 = next(t for t, v in trace if v >= 0.9 * 2.0)
    late = [v for t, v in trace if t > 5.0]
    ss_error = abs(2.0 - sum(late) / len(late))
    overshoot = max(v for _, v in trace) - 2.0
    print(
        f"0->2 m/s step: 90 % after {t90:.2f} s, steady-state error {ss_error:.3f} m/s, overshoot "
        f"{overshoot:.3f} m/s"
    )
    assert t90 < 1.5 * 0.8
    assert ss_error < 0.1 * 0.5


def test_offboard_position_and_offset_frames():
    sim = lockstep_sitl()
    _takeoff(sim, 10.0)
    ap = sim.autopilot
    ap.set_offboard_setpoint(
        OffboardSetpoint(OffboardFrame.LOCAL_NED, position=(5.0, -3.0, -8.0), yaw=math.pi / 2)
    )
    assert ap.set_mode(FlightMode.OFFBOARD) == 0
    for i in range(12 * 250):
        if i % 12 == 0:
            ap.set_offboard_setpoint(ap.offboard)
        sim.step()
    s = sim.vehicle.state()
    assert math.dist(s.position, (5.0, -3.0, -8.0)) < 0.2
    assert abs(s.euler[2] - math.pi / 2) < 0.05
    # body offset: 4 m forward while facing east is 4 m east of here
    ap.set_offboard_setpoint(
        OffboardSetpoint(OffboardFrame.BODY_OFFSET_NED, position=(4.0, 0.0, 0.0), yaw=0.0)
    )
    for i in range(10 * 250):
        if i % 12 == 0:
            ap.set_offboard_setpoint(ap.offboard)
        sim.step()
    s = sim.vehicle.state()
    assert math.dist(s.position, (5.0, 1.0, -8.0)) < 0.3, s.position
    assert abs(s.euler[2] - math.pi / 2) < 0.05  # body-frame yaw 0 keeps the heading


def test_a_vehicle_started_in_the_air_holds_there_armed():
    """VehicleConfig.start_altitude_m (training resets): armed, flying, holding its start point from the
    first step."""
    from skytrack.sim.config import VehicleConfig

    sim = lockstep_sitl(
        vehicle=VehicleConfig(start_altitude_m=25.0, start_north_m=12.0, home_heading_deg=40.0)
    )
    ap = sim.autopilot
    assert ap.armed and not ap.landed and ap.mode is FlightMode.HOLD
    worst, heading = 0.0, []
    for _ in range(4 * 250):
        sim.step()
        s = sim.vehicle.state()
        worst = max(worst, math.dist(s.position, (12.0, 0.0, -25.0)))
        heading.append(math.degrees(s.euler[2]))
    print(f"in-air start at 25 m: worst deviation {worst:.3f} m over 4 s (the motors spin up)")
    assert worst < 0.4 and abs(s.velocity[2]) < 0.1 and not s.on_ground
    assert max(abs(h - 40.0) for h in heading) < 1.0
    assert ap.armed and ap.mode is FlightMode.HOLD and ap.land() == 0  # and it lands as any flying vehicle
    for _ in range(40 * 250):
        sim.step()
        if ap.landed:
            break
    assert ap.landed
