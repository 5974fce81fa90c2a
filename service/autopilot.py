"""The autopilot: flight modes, arming, failsafes and the navigator, after PX4's commander.

`Autopilot.update` runs at the autopilot rate: it takes the state estimate,
decides what the vehicle should do in its current mode, checks the failsafes
and returns the four ESC commands. Everything a ground station or companion
computer can ask for is a typed method here (`arm`, `set_mode`, `takeoff`,
`set_offboard_setpoint`, ...) returning a `CommandResult`; the MAVLink
endpoint only translates messages into these calls, and the training
environment calls them directly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from enum import IntEnum

from skytrack.service.calibration import Calibration
from skytrack.service.control import (
    NAN,
    ControlGains,
    MulticopterController,
    TrajectorySetpoint,
    esc_from_thrust,
)
from skytrack.service.geofence import Zone, zone_breach, zones_of
from skytrack.service.mission import PAYLOAD_COMMANDS, POSITION_COMMANDS, Cmd, Frame, MissionItem, MissionType
from skytrack.service.modes import STICK_MODES, FlightMode
from skytrack.service.params import ParamStore
from skytrack.sim.faults import Faults
from skytrack.sim.geometry import LocalFrame, Quat, Vec3, quat_from_euler, quat_normalized, wrap_pi
from skytrack.sim.vehicle import VehicleState

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming
MANUAL_VEL_MAX = 5.0


class CommandResult(IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class Severity(IntEnum):
    """MAV_SEVERITY values."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


class LandedState(IntEnum):
    """MAV_LANDED_STATE values."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class OffboardFrame(IntEnum):
    """MAV_FRAME values PX4 accepts for SET_POSITION_TARGET_LOCAL_NED."""

    LOCAL_NED = 1
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9


@dataclass(frozen=True, slots=True)
class OffboardSetpoint:
    """A decoded SET_POSITION_TARGET_LOCAL_NED: None means the field is ignored."""

    frame: OffboardFrame
    position: Vec3 | None = None
    velocity: Vec3 | None = None
    yaw: float | None = None
    yaw_rate: float | None = None


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """A decoded SET_ATTITUDE_TARGET: an attitude (with an optional yaw-rate feed-forward), or body rates
    alone, and the collective thrust, normalised 0..1 as the mixer takes it (hover is MPC_THR_HOVER)."""

    attitude: Quat | None
    rates: Vec3 | None
    thrust: float


MAX_BODY_RATE_RPS = 20.0  # a body-rate setpoint beyond this is nonsense, refused


def validate_attitude(sp: AttitudeSetpoint) -> None:
    if sp.attitude is None and sp.rates is None:
        raise OffboardSetpointError("neither attitude nor body rates are set")
    if not (math.isfinite(sp.thrust) and 0.0 <= sp.thrust <= 1.0):
        raise OffboardSetpointError(f"thrust {sp.thrust} is not within 0..1")
    if sp.attitude is not None:
        if not all(math.isfinite(v) for v in sp.attitude):
            raise OffboardSetpointError(f"attitude {sp.attitude} is not finite")
        if abs(math.sqrt(sum(v * v for v in sp.attitude)) - 1.0) > 0.1:
            raise OffboardSetpointError(f"attitude {sp.attitude} is not a unit quaternion")
    if sp.rates is not None and not all(math.isfinite(v) and abs(v) <= MAX_BODY_RATE_RPS for v in sp.rates):
        raise OffboardSetpointError(
            f"body rates {sp.rates} are not finite or beyond {MAX_BODY_RATE_RPS} rad/s"
        )


class OffboardSetpointError(ValueError):
    """A setpoint PX4 would drop: it says which field was bad."""


SAY_BURST = 5  # STATUSTEXTs of one cause per second of sim time
CBRK_FLIGHTTERM_ENGAGED = 121212  # PX4's magic value: flight termination disabled
MAX_SETPOINT_DISTANCE_M = 10_000.0  # offboard positions and repositions: this far from home at most
MAX_SETPOINT_SPEED_MPS = 50.0
MAX_HEIGHT_M = 1_000.0  # above home
MIN_HEIGHT_M = -100.0


def validate_offboard(sp: OffboardSetpoint) -> None:
    if sp.position is None and sp.velocity is None:
        raise OffboardSetpointError("neither position nor velocity is set (only these are supported)")
    for name, vec in (("position", sp.position), ("velocity", sp.velocity)):
        if vec is not None and not all(math.isfinite(v) for v in vec):
            raise OffboardSetpointError(f"{name} {vec} is not finite")
    if sp.position is not None and (
        math.hypot(sp.position[0], sp.position[1]) > MAX_SETPOINT_DISTANCE_M
        or not MIN_HEIGHT_M <= -sp.position[2] <= MAX_HEIGHT_M
    ):
        raise OffboardSetpointError(f"position {sp.position} is out of range")
    if sp.velocity is not None and math.sqrt(sum(v * v for v in sp.velocity)) > MAX_SETPOINT_SPEED_MPS:
        raise OffboardSetpointError(f"velocity {sp.velocity} is out of range")
    for name, val in (("yaw", sp.yaw), ("yaw_rate", sp.yaw_rate)):
        if val is not None and not math.isfinite(val):
            raise OffboardSetpointError(f"{name} {val} is not finite")


FOLLOW_TARGET_TIMEOUT_US = 3_000_000  # PX4's Follow Me counts a target lost after this without a message


@dataclass(frozen=True, slots=True)
class FollowTarget:
    """The last FOLLOW_TARGET: position (local frame), velocity (NaN unknown), when it came."""

    position: Vec3
    velocity: tuple[float, float]
    received_us: int


ORBIT_DEFAULT_RADIUS_M = 10.0
ORBIT_MAX_RADIUS_M = 1000.0  # PX4's MC_ORBIT_RAD_MAX
ORBIT_DEFAULT_SPEED_MPS = 1.0  # PX4's FlightTaskOrbit default


@dataclass(frozen=True, slots=True)
class Orbit:
    """A circle to fly (MAV_CMD_DO_ORBIT): centre in the local frame, radius, direction, tangential speed,
    ORBIT_YAW_BEHAVIOUR, height (down) and the heading it started with."""

    north: float
    east: float
    radius: float
    clockwise: bool
    speed: float
    yaw_behaviour: int
    down: float
    heading: float


class RtlPhase(IntEnum):
    CLIMB = 0
    RETURN = 1
    DESCEND = 2
    LOITER = 3
    LAND = 4


class Autopilot:
    """PX4's multicopter behaviour over a state estimate; returns ESC commands."""

    def __init__(
        self, params: ParamStore, rate_hz: float, home: LocalFrame, faults: Faults | None = None
    ) -> None:
        self.params = params
        self.faults = faults or Faults()  # the simulator's injected failures, as the autopilot senses them
        self._gps_lost_us: int | None = None
        self.rate_hz = rate_hz
        self.dt = 1.0 / rate_hz
        self.home = home  # the local frame's origin, where the vehicle boots
        self.home_ned: Vec3 = (0.0, 0.0, 0.0)  # home in that frame: MAV_CMD_DO_SET_HOME moves it
        self.controller = MulticopterController(ControlGains.from_params(params), self.dt)
        self.statustexts: deque[tuple[Severity, str]] = deque(maxlen=64)
        self.reached: deque[int] = deque(maxlen=64)
        self.payload_commands: deque[MissionItem] = deque(maxlen=64)  # mission items for the gimbal, camera

        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed = True
        self.time_us = 0
        self.state: VehicleState | None = None
        self.terminated = False
        self.crashed = False
        self._said: dict[str, tuple[int, int, int]] = {}  # cause -> (second, said in it, held back)

        self._arm_time_us = 0
        self.takeoff_time_us = 0  # sim time of the last take-off since arming (0: none), FLIGHT_INFORMATION
        self.motor_test: dict[int, tuple[float, int]] = {}  # motor index -> (ESC 0..1, until this sim time)
        self._took_off = False
        self._landed_since_us = 0
        self._land_candidate_us: int | None = None
        self._hold: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._takeoff_alt = 0.0  # down coordinate to take off to
        self._land_xy = (0.0, 0.0)
        self._rtl_phase = RtlPhase.CLIMB
        self._rtl_alt = 0.0
        self._phase_since_us = 0
        self.offboard: OffboardSetpoint | None = None
        self.offboard_attitude: AttitudeSetpoint | None = None  # the latest kind of setpoint wins
        self.orbit_sp: Orbit | None = None
        self.follow_target: FollowTarget | None = None
        self._follow_filtered: Vec3 | None = None
        self._follow_course = 0.0
        self._follow_lost_said = False
        self.roi: Vec3 | None = None  # region of interest (local frame): the nose and the camera point at it
        self.calibration = Calibration(lambda text: self.say(Severity.INFO, text))
        self.boot_us = 0  # sim time of the last (re)boot: time_boot_ms counts from here
        self._offboard_rx_us: int | None = None
        self._manual: tuple[float, float, float, float] | None = None
        self._manual_rx_us = 0
        self._battery_stage = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self._fence_breached = False
        self._thrusts = [0.0, 0.0, 0.0, 0.0]
        self.esc = [0.0, 0.0, 0.0, 0.0]

        self.missions: dict[int, list[MissionItem]] = {t: [] for t in MissionType}
        self.fence_zones: list[
            Zone
        ] = []  # the uploaded fence (polygons, circles), enforced with the cylinder
        self.mission_current = 0
        self.mission_finished = False
        self._mission_speed: float | None = None
        self._item_arrived_us: int | None = None
        self._mission_takeoff_done = False
        self._mission_climb: Vec3 | None = None

    # ------------------------------------------------------------------ helpers

    def say(self, severity: Severity, text: str) -> None:
        """A STATUSTEXT, rate-limited per cause (the text before its first colon): SAY_BURST a second at
        most, and the first one after a quiet spell says how many were held back."""
        cause = text.split(":", 1)[0]
        window, count, held = self._said.get(cause, (-1, 0, 0))
        second = self.time_us // 1_000_000
        if second != window:
            window, count = second, 0
        if count >= SAY_BURST:
            self._said[cause] = (window, count, held + 1)
            return
        if held:
            text = f"{text} (+{held} held back)"
        self._said[cause] = (window, count + 1, 0)
        self.statustexts.append((severity, text[:50]))

    def _count_flight(self) -> None:
        """COM_FLIGHT_UUID counts flights: one more at every arming, saved with the parameters (PX4)."""
        self.params.set("COM_FLIGHT_UUID", int(self.params["COM_FLIGHT_UUID"]) + 1)

    @property
    def arm_time_us(self) -> int:
        """Sim time of the arming, 0 while disarmed (PX4's vehicle_status.armed_time)."""
        return self._arm_time_us if self.armed else 0

    def test_motor(self, motor: int, value: float, timeout_s: float) -> CommandResult:
        """PX4's motor test (Commander::handle_command_motor_test and handleCommandActuatorTest): motor
        `motor` (0-based) at `value` (0..1 of full throttle; below 0 stops it) for at most 3 s, disarmed only
        and with COM_MOT_TEST_EN set; the ESC output falls back to 0 when the time is up."""
        if self.armed or int(self.params["COM_MOT_TEST_EN"]) != 1:
            return CommandResult.DENIED
        if value < 0.0:
            self.motor_test.pop(motor, None)
            return CommandResult.ACCEPTED
        timeout_us = int(timeout_s * 1e6) if 0 < timeout_s <= 3.0 else 3_000_000
        self.motor_test[motor] = (min(value, 1.0), self.time_us + timeout_us)
        self.say(Severity.INFO, f"Motor test: motor {motor + 1} at {value * 100:.0f} %")
        return CommandResult.ACCEPTED

    def _motor_test_esc(self) -> list[float]:
        """The ESC outputs while disarmed: 0, except a motor under test until its time is up."""
        for motor, (_, until) in list(self.motor_test.items()):
            if self.time_us >= until:
                del self.motor_test[motor]
        return [self.motor_test[i][0] if i in self.motor_test else 0.0 for i in range(4)]

    def params_changed(self) -> None:
        self.controller.gains = ControlGains.from_params(self.params)

    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode is FlightMode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl_phase is RtlPhase.LAND):
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def fence_enabled(self) -> bool:
        """Whether any fence is set and acted on (GF_ACTION not None): what SYS_STATUS reports."""
        p = self.params
        has_fence = p["GF_MAX_HOR_DIST"] > 0 or p["GF_MAX_VER_DIST"] > 0 or bool(self.fence_zones)
        return has_fence and int(p["GF_ACTION"]) != 0

    @property
    def fence_breached(self) -> bool:
        return self._fence_breached

    @property
    def prearm_ok(self) -> bool:
        return self._prearm_failure() is None

    def _prearm_failure(self) -> str | None:
        if self.crashed:
            return "vehicle crashed, restart the simulation"
        if self.terminated:
            return "flight terminated, restart the vehicle"
        if not self.landed:
            return "vehicle is not landed"
        if self.calibration.running:
            return "calibration in progress"
        if self.faults.gps_off:
            return "no GPS fix"
        s = self.state
        if s is not None and s.battery_charge < self.params["BAT_LOW_THR"]:
            return f"low battery ({s.battery_charge:.0%})"
        return None

    def _here(self) -> Vec3:
        return self.state.position if self.state else (0.0, 0.0, 0.0)

    def _yaw(self) -> float:
        return self.state.euler[2] if self.state else 0.0

    def _latch_hold(self) -> None:
        """Hold where we are, braking first: aim a little ahead along the velocity."""
        s = self.state
        if s is None:
            self._hold = (0.0, 0.0, 0.0)
            return
        lead = 0.3
        self._hold = (
            s.position[0] + s.velocity[0] * lead,
            s.position[1] + s.velocity[1] * lead,
            s.position[2] + s.velocity[2] * lead,
        )
        self._yaw_sp = s.euler[2]

    # ------------------------------------------------------------------ commands

    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult.ACCEPTED
        failure = self._prearm_failure()
        if failure and not (force and not self.terminated):
            self.say(Severity.CRITICAL, f"Arming denied: {failure}")
            return CommandResult.TEMPORARILY_REJECTED
        self.armed = True
        self._arm_time_us = self.time_us
        self.takeoff_time_us = 0
        self.motor_test.clear()
        self._count_flight()
        self._took_off = False
        self.controller.reset()
        self._yaw_sp = self._yaw()
        self._latch_hold()
        self.say(Severity.INFO, "Armed by external command")
        return CommandResult.ACCEPTED

    def start_in_air(self) -> None:
        """Begin armed and flying, holding the current position: for a vehicle the simulation starts
        in the air
        (`VehicleConfig.start_altitude_m`). No PX4 command does this; the SITL calls it before its
        first step."""
        self.armed = True
        self.landed = False
        self._took_off = True
        self._arm_time_us = self.takeoff_time_us = self.time_us
        self._count_flight()
        self.controller.reset()
        self._enter(FlightMode.HOLD)
        self.say(Severity.INFO, "Started in the air, holding")

    def disarm(self, force: bool = False, reason: str = "external command") -> CommandResult:
        if not self.armed:
            return CommandResult.ACCEPTED
        if not self.landed and not force:
            self.say(Severity.CRITICAL, "Disarming denied: not landed")
            return CommandResult.TEMPORARILY_REJECTED
        self.armed = False
        self.controller.reset()
        self.say(Severity.INFO, f"Disarmed by {reason}")
        return CommandResult.ACCEPTED

    def report_crash(self, reason: str) -> None:
        """The airframe is broken (the simulator's wreck): motors off, disarmed, said once."""
        if self.crashed:
            return
        self.crashed = True
        self.armed = False
        self.controller.reset()
        self.say(Severity.EMERGENCY, f"Crash detected: {reason}; disarmed")

    def terminate(self) -> CommandResult:
        """Flight termination: motors off for good. Behind PX4's circuit breaker: refused while
        CBRK_FLIGHTTERM holds its default, 121212 (the breaker engaged)."""
        if int(self.params["CBRK_FLIGHTTERM"]) == CBRK_FLIGHTTERM_ENGAGED:
            self.say(Severity.CRITICAL, "Flight termination disabled (CBRK_FLIGHTTERM)")
            return CommandResult.DENIED
        self.terminated = True
        self.armed = False
        self.say(Severity.EMERGENCY, "Flight termination active")
        return CommandResult.ACCEPTED

    def set_mode(self, mode: FlightMode, *, reason: str | None = None) -> CommandResult:
        """Switch mode as PX4's commander does; refuse modes that cannot run now."""
        if mode is FlightMode.OFFBOARD and not self._offboard_fresh():
            self.say(Severity.CRITICAL, "Switching to Offboard is currently not available")
            return CommandResult.TEMPORARILY_REJECTED
        if mode in STICK_MODES and not self._manual_fresh():
            self.say(Severity.CRITICAL, f"{mode.label} mode not available: no manual control")
            return CommandResult.TEMPORARILY_REJECTED
        if mode is FlightMode.FOLLOW and self.landed:
            self.say(Severity.CRITICAL, "Follow Me: take off first")
            return CommandResult.TEMPORARILY_REJECTED
        if mode is FlightMode.ORBIT and (self.orbit_sp is None or self.landed):
            self.say(Severity.CRITICAL, "Orbit: start it with MAV_CMD_DO_ORBIT while flying")
            return CommandResult.TEMPORARILY_REJECTED
        if mode is FlightMode.MISSION and not self.missions[MissionType.MISSION]:
            self.say(Severity.CRITICAL, "Mode switch rejected: no valid mission")
            return CommandResult.TEMPORARILY_REJECTED
        if mode is FlightMode.MISSION and (why := self._mission_infeasible()) is not None:
            self.say(Severity.CRITICAL, f"Mission rejected: {why}")
            return CommandResult.DENIED
        if mode is self.mode and mode is not FlightMode.TAKEOFF:
            return CommandResult.ACCEPTED
        self._enter(mode)
        if reason:
            self.say(Severity.WARNING, f"Failsafe: {reason}, activating {mode.label}")
        return CommandResult.ACCEPTED

    def _enter(self, mode: FlightMode) -> None:
        previous = self.mode
        self.mode = mode
        self._phase_since_us = self.time_us
        here = self._here()
        if mode in (FlightMode.HOLD, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.FOLLOW):
            self._latch_hold()
        if mode in STICK_MODES:
            self._yaw_sp = self._yaw()
        elif mode is FlightMode.TAKEOFF:
            self._latch_hold()
            self._takeoff_alt = -self.params["MIS_TAKEOFF_ALT"]
        elif mode is FlightMode.LAND:
            self._land_xy = (here[0], here[1])
            self._yaw_sp = self._yaw()
        elif mode is FlightMode.RTL:
            self._enter_rtl_phases()
        elif mode is FlightMode.MISSION:
            if previous is not FlightMode.MISSION:
                if self.mission_finished:
                    self.mission_current = 0
                    self.mission_finished = False
                self._start_item()
        elif mode is FlightMode.OFFBOARD:
            self._yaw_sp = self._yaw()

    def takeoff(self, altitude_amsl: float = NAN) -> CommandResult:
        if not self.armed:
            self.say(Severity.CRITICAL, "Takeoff denied: vehicle not armed")
            return CommandResult.TEMPORARILY_REJECTED
        if not self.landed and self.mode is not FlightMode.TAKEOFF:
            self.say(Severity.WARNING, "Takeoff denied: already in air")
            return CommandResult.TEMPORARILY_REJECTED
        if math.isfinite(altitude_amsl) and altitude_amsl - self.home.alt_m > MAX_HEIGHT_M:
            self.say(Severity.CRITICAL, f"Takeoff denied: {altitude_amsl - self.home.alt_m:.0f} m above home")
            return CommandResult.DENIED
        self._enter(FlightMode.TAKEOFF)
        # as PX4: an altitude below a safe minimum above home (0 or NaN from many clients) means
        # MIS_TAKEOFF_ALT
        if math.isfinite(altitude_amsl) and altitude_amsl >= self.home.alt_m + 1.0:
            self._takeoff_alt = self.home.alt_m - altitude_amsl
        return CommandResult.ACCEPTED

    def land(self) -> CommandResult:
        return self.set_mode(FlightMode.LAND)

    @property
    def home_global(self) -> Vec3:
        """Home as latitude, longitude (degrees) and altitude AMSL (m)."""
        return self.home.to_global(*self.home_ned)

    def set_home(self, lat_deg: float, lon_deg: float, alt_amsl: float, use_current: bool) -> CommandResult:
        """MAV_CMD_DO_SET_HOME as PX4's commander takes it: here, or a given finite position (DENIED
        otherwise, and beyond the range every setpoint is held to). Return and the geofence use it; the
        local frame's origin stays where the vehicle booted, as PX4's does."""
        if use_current:
            if self.state is None:
                return CommandResult.TEMPORARILY_REJECTED
            self.home_ned = self._here()
        else:
            if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_amsl)):
                return CommandResult.DENIED
            if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
                return CommandResult.DENIED
            n, e, d = self.home.to_ned(lat_deg, lon_deg, alt_amsl)
            if math.hypot(n, e) > MAX_SETPOINT_DISTANCE_M or not -MAX_HEIGHT_M <= d <= -MIN_HEIGHT_M:
                self.say(Severity.CRITICAL, "Home denied: too far from where the vehicle started")
                return CommandResult.DENIED
            self.home_ned = (n, e, d)
        lat, lon, alt = self.home_global
        self.say(Severity.INFO, f"Home position: {lat:.7f}, {lon:.7f}, {alt:.2f}")
        return CommandResult.ACCEPTED

    def return_to_launch(self) -> CommandResult:
        return self.set_mode(FlightMode.RTL)

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl: float) -> CommandResult:
        """MAV_CMD_DO_REPOSITION (goto): fly there and hold (NaN keeps the current value)."""
        if not self.armed or self.landed:
            return CommandResult.TEMPORARILY_REJECTED
        here = self._here()
        n, e, d = here
        if math.isfinite(lat_deg) and math.isfinite(lon_deg):
            if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
                self.say(Severity.CRITICAL, "Reposition denied: latitude or longitude out of range")
                return CommandResult.DENIED
            n, e, _ = self.home.to_ned(lat_deg, lon_deg, self.home.alt_m)
            if math.hypot(n, e) > MAX_SETPOINT_DISTANCE_M:
                self.say(Severity.CRITICAL, "Reposition denied: too far from home")
                return CommandResult.DENIED
        if math.isfinite(alt_amsl):
            d = self.home.alt_m - alt_amsl
            if not MIN_HEIGHT_M <= -d <= MAX_HEIGHT_M:
                self.say(Severity.CRITICAL, "Reposition denied: altitude out of range")
                return CommandResult.DENIED
        self._enter(FlightMode.HOLD)
        self._hold = (n, e, d)
        return CommandResult.ACCEPTED

    def set_offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        """Accept a setpoint (raises OffboardSetpointError for one PX4 would drop).

        Offset frames are relative to where the vehicle is when the setpoint
        arrives, so they are made absolute here, once.
        """
        validate_offboard(sp)
        if sp.position is not None and sp.frame in (
            OffboardFrame.LOCAL_OFFSET_NED,
            OffboardFrame.BODY_OFFSET_NED,
        ):
            x, y, z = sp.position
            if sp.frame is OffboardFrame.BODY_OFFSET_NED:
                c, sn = math.cos(self._yaw()), math.sin(self._yaw())
                x, y = c * x - sn * y, sn * x + c * y
            here = self._here()
            frame = (
                OffboardFrame.LOCAL_NED
                if sp.frame is OffboardFrame.LOCAL_OFFSET_NED
                else OffboardFrame.BODY_NED
            )
            sp = replace(sp, frame=frame, position=(here[0] + x, here[1] + y, here[2] + z))
            if frame is OffboardFrame.BODY_NED:
                # the position is now absolute; only the velocity still needs the body rotation
                yaw = None if sp.yaw is None else wrap_pi(sp.yaw + self._yaw())
                sp = replace(
                    sp, frame=OffboardFrame.LOCAL_NED, velocity=self._body_to_ned(sp.velocity), yaw=yaw
                )
        self.offboard = sp
        self.offboard_attitude = None
        self._offboard_rx_us = self.time_us

    def set_attitude_setpoint(self, sp: AttitudeSetpoint) -> None:
        """Accept an attitude or body-rate setpoint (raises OffboardSetpointError for one PX4 would drop);
        in Offboard it replaces the position and velocity setpoints until one of those comes again."""
        validate_attitude(sp)
        if sp.attitude is not None:
            sp = replace(sp, attitude=quat_normalized(sp.attitude))
        self.offboard_attitude = sp
        self.offboard = None
        self._offboard_rx_us = self.time_us

    def _body_to_ned(self, v: Vec3 | None) -> Vec3 | None:
        if v is None:
            return None
        c, sn = math.cos(self._yaw()), math.sin(self._yaw())
        return (c * v[0] - sn * v[1], sn * v[0] + c * v[1], v[2])

    def set_manual_control(self, x: float, y: float, z: float, r: float) -> None:
        """MANUAL_CONTROL sticks, each -1..1 (z 0..1 with 0.5 centred), as PX4 normalises them."""
        vals = (x, y, z, r)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"manual control {vals} is not finite")
        self._manual = (
            max(-1.0, min(1.0, x)),
            max(-1.0, min(1.0, y)),
            max(0.0, min(1.0, z)),
            max(-1.0, min(1.0, r)),
        )
        self._manual_rx_us = self.time_us

    def set_mission(self, mission_type: int, items: list[MissionItem]) -> None:
        self.missions[mission_type] = list(items)
        if mission_type == MissionType.FENCE:
            self.fence_zones = zones_of(self.missions[MissionType.FENCE], self.home)
        if mission_type == MissionType.MISSION:
            self.mission_current = 0
            self.mission_finished = False
            if self.mode is FlightMode.MISSION:
                self._start_item()

    def set_mission_current(self, seq: int) -> CommandResult:
        items = self.missions[MissionType.MISSION]
        if not 0 <= seq < len(items):
            return CommandResult.DENIED
        self.mission_current = seq
        self.mission_finished = False
        if self.mode is FlightMode.MISSION:
            self._start_item()
        return CommandResult.ACCEPTED

    def orbit(
        self, radius: float, speed: float, yaw_behaviour: float, lat: float, lon: float, alt_amsl: float
    ) -> CommandResult:
        """MAV_CMD_DO_ORBIT as PX4 flies it: a circle of |radius| (positive clockwise) at `speed` around
        lat/lon (NaN: here, or the current orbit's centre) at alt (NaN: the current height); NaN radius
        or speed keep the current orbit's or the defaults. Only in the air; bad values DENIED."""
        if not self.armed or self.landed:
            self.say(Severity.CRITICAL, "Orbit denied: not flying")
            return CommandResult.TEMPORARILY_REJECTED
        here, now = self._here(), self.orbit_sp
        if not math.isfinite(radius):
            radius = now.radius * (1 if now.clockwise else -1) if now else ORBIT_DEFAULT_RADIUS_M
        if not 1.0 <= abs(radius) <= ORBIT_MAX_RADIUS_M:
            self.say(Severity.CRITICAL, f"Orbit denied: radius {radius:g} m out of 1..{ORBIT_MAX_RADIUS_M:g}")
            return CommandResult.DENIED
        if not math.isfinite(speed):
            speed = now.speed if now else ORBIT_DEFAULT_SPEED_MPS
        if not 0.0 < abs(speed) <= self.params["MPC_XY_VEL_MAX"]:
            return CommandResult.DENIED
        if math.isfinite(lat) and math.isfinite(lon):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return CommandResult.DENIED
            n, e, _ = self.home.to_ned(lat, lon, self.home.alt_m)
        elif now is not None:
            n, e = now.north, now.east
        else:
            n, e = here[0], here[1]
        if math.hypot(n, e) > MAX_SETPOINT_DISTANCE_M:
            return CommandResult.DENIED
        down = self.home.alt_m - alt_amsl if math.isfinite(alt_amsl) else here[2]
        if not MIN_HEIGHT_M <= -down <= MAX_HEIGHT_M:
            return CommandResult.DENIED
        behaviour = int(yaw_behaviour) if math.isfinite(yaw_behaviour) and 0 <= yaw_behaviour <= 4 else 0
        clockwise = (radius > 0) == (speed > 0)
        self.orbit_sp = Orbit(n, e, abs(radius), clockwise, abs(speed), behaviour, down, self._yaw())
        if self.mode is not FlightMode.ORBIT:
            self._enter(FlightMode.ORBIT)
        return CommandResult.ACCEPTED

    def set_roi(self, lat: float, lon: float, alt_amsl: float) -> CommandResult:
        """MAV_CMD_DO_SET_ROI_LOCATION: in Hold and Mission the vehicle turns its nose to the location, and
        the gimbal points the camera at it, until DO_SET_ROI_NONE."""
        if not all(math.isfinite(v) for v in (lat, lon)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return CommandResult.DENIED
        n, e, d = self.home.to_ned(lat, lon, alt_amsl if math.isfinite(alt_amsl) else self.home.alt_m)
        if math.hypot(n, e) > MAX_SETPOINT_DISTANCE_M:
            return CommandResult.DENIED
        self.roi = (n, e, d)
        return CommandResult.ACCEPTED

    def clear_roi(self) -> CommandResult:
        self.roi = None
        return CommandResult.ACCEPTED

    def reboot(self) -> CommandResult:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (reboot): only disarmed, as PX4. The autopilot starts over (Hold,
        no setpoints, orbit or region of interest, the mission from its start, a termination cleared, home
        where it stands, time_boot_ms from 0); parameters and stored missions stay, and so do the links."""
        if self.armed:
            self.say(Severity.CRITICAL, "Reboot denied: vehicle armed")
            return CommandResult.DENIED
        self.calibration = Calibration(lambda text: self.say(Severity.INFO, text))
        self.mode = FlightMode.HOLD
        self.offboard, self.offboard_attitude, self._offboard_rx_us = None, None, None
        self.orbit_sp, self.roi = None, None
        self.mission_current, self.mission_finished, self._mission_speed = 0, False, None
        self.terminated = False
        self._took_off = False
        self._fence_breached = False
        self._battery_stage = 0
        self.home_ned = (*self._here()[:2], 0.0)
        self.boot_us = self.time_us
        self.statustexts.clear()
        self.say(Severity.INFO, "Rebooted")
        return CommandResult.ACCEPTED

    def set_follow_target(self, lat: float, lon: float, alt_amsl: float, vn: float, ve: float) -> None:
        """A FOLLOW_TARGET from the ground station (raises ValueError for one PX4 would ignore)."""
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"target position {lat}, {lon} is not a position")
        n, e, d = self.home.to_ned(lat, lon, alt_amsl if math.isfinite(alt_amsl) else self.home.alt_m)
        if math.hypot(n, e) > MAX_SETPOINT_DISTANCE_M:
            raise ValueError("target too far from home")
        self.follow_target = FollowTarget((n, e, d), (vn, ve), self.time_us)
        self._follow_lost_said = False

    def land_start(self) -> CommandResult:
        """MAV_CMD_DO_LAND_START as PX4's navigator takes it: fly the mission from its DO_LAND_START marker
        (the planned landing), or CANCELLED when the mission has none."""
        items = self.missions[MissionType.MISSION]
        start = next((i for i, item in enumerate(items) if item.command == Cmd.DO_LAND_START), None)
        if start is None:
            self.say(Severity.WARNING, "Planned mission landing not available")
            return CommandResult.CANCELLED
        self.set_mission_current(start)
        if self.mode is FlightMode.MISSION:
            return CommandResult.ACCEPTED
        return self.set_mode(FlightMode.MISSION)

    def pause_continue(self, resume: bool) -> CommandResult:
        """MAV_CMD_DO_PAUSE_CONTINUE as MAVLink defines it (PX4 itself leaves it out): pause holds where the
        vehicle is; continue resumes the mission it paused, from its current item."""
        if not resume:
            if not self.armed or self.landed:
                return CommandResult.TEMPORARILY_REJECTED
            return self.set_mode(FlightMode.HOLD)
        items = self.missions[MissionType.MISSION]
        if self.mode is not FlightMode.HOLD or not items or self.mission_finished:
            self.say(Severity.WARNING, "Continue rejected: no paused mission")
            return CommandResult.DENIED
        return self.set_mode(FlightMode.MISSION)

    def _manual_fresh(self) -> bool:
        timeout_us = self.params["COM_RC_LOSS_T"] * 1e6
        return self._manual is not None and self.time_us - self._manual_rx_us <= timeout_us

    def _offboard_fresh(self) -> bool:
        return (
            self._offboard_rx_us is not None
            and self.time_us - self._offboard_rx_us <= self.params["COM_OF_LOSS_T"] * 1e6
        )

    # ------------------------------------------------------------------ the loop

    def update(self, time_us: int, state: VehicleState) -> list[float]:
        """One autopilot step: returns the ESC commands (0..1) for the four motors."""
        self.time_us = time_us
        self.state = state
        self.calibration.tick(time_us)
        if not self.armed:
            # Disarmed, the land detector can only go by motion: a vehicle that is
            # falling (force-disarmed in the air) is not landed and may not arm.
            self.landed = math.sqrt(sum(v * v for v in state.velocity)) < 0.5
            self._land_candidate_us = None
            self.esc = self._motor_test_esc() if self.motor_test else [0.0, 0.0, 0.0, 0.0]
            return self.esc

        self._check_failsafes(state)
        if not self.armed:  # a failsafe may have disarmed
            self.esc = [0.0, 0.0, 0.0, 0.0]
            return self.esc

        if self.mode is FlightMode.OFFBOARD and self.offboard_attitude is not None:
            return self._attitude_offboard_step(state, self.offboard_attitude)
        if self.mode in STICK_MODES:
            return self._stick_step(state)
        sp, xy_limit = self._setpoint(state)
        if self.roi is not None and self.mode in (FlightMode.HOLD, FlightMode.MISSION):
            self._yaw_towards(state, (self.roi[0], self.roi[1]))
        wants_to_climb = (math.isfinite(sp.velocity[2]) and sp.velocity[2] < -0.2) or (
            math.isfinite(sp.position[2]) and sp.position[2] < state.position[2] - 0.3
        )
        if self.landed and not wants_to_climb:
            # Sitting on the ground: spin at idle, keep integrators clean (PX4's spool-up state).
            self.controller.reset()
            self._yaw_sp = state.euler[2]
            thrusts = [0.0, 0.0, 0.0, 0.0]
            self.controller.collective = 0.0
        else:
            thrusts = self.controller.update(state, sp, self._yaw_sp, xy_limit)
        self._thrusts = thrusts
        self._update_landed(state, wants_to_climb)
        self.esc = esc_from_thrust(thrusts) if self.armed else [0.0] * 4
        return self.esc

    def _attitude_offboard_step(self, state: VehicleState, sp: AttitudeSetpoint) -> list[float]:
        """Offboard attitude or body rates (PX4's offboard attitude and rate control): the position and
        velocity controllers stand aside; thrust above hover lifts off, below it the land detector lands."""
        hover = self.params["MPC_THR_HOVER"]
        thrust = min(sp.thrust, self.params["MPC_THR_MAX"])
        wants_to_climb = thrust > hover
        if self.landed and not wants_to_climb:
            self.controller.reset()
            self._yaw_sp = state.euler[2]
            thrusts = [0.0, 0.0, 0.0, 0.0]
            self.controller.collective = 0.0
        elif sp.attitude is not None:
            yaw_ff = sp.rates[2] if sp.rates is not None else 0.0
            thrusts = self.controller.attitude_step(state, sp.attitude, thrust, yaw_ff)
            self.controller.collective = thrust
        else:
            assert sp.rates is not None
            thrusts = self.controller.rates_step(state, sp.rates, thrust)
            self.controller.collective = thrust
        self._thrusts = thrusts
        self._update_landed(state, wants_to_climb, descending=thrust < hover)
        self.esc = esc_from_thrust(thrusts) if self.armed else [0.0] * 4
        return self.esc

    def _throttle(self, z: float) -> float:
        """The throttle stick (0..1) as PX4's thrust curve maps it: hover thrust at mid-stick."""
        p = self.params
        lo, hover, hi = p["MPC_THR_MIN"], p["MPC_THR_HOVER"], p["MPC_THR_MAX"]
        return lo + (hover - lo) * z / 0.5 if z < 0.5 else hover + (hi - hover) * (z - 0.5) / 0.5

    def _stick_step(self, state: VehicleState) -> list[float]:
        """Manual, Stabilized, Acro and Altitude from MANUAL_CONTROL, as PX4 flies a multicopter in them:
        Manual and Stabilized tilt with the sticks and take the throttle as thrust; Acro takes the sticks
        as body rates; Altitude tilts with the sticks and holds its height, the throttle a climb rate."""
        p = self.params
        x, y, z, r = self._manual or (0.0, 0.0, 0.5, 0.0)
        deadzone = 0.05
        x, y, r = (0.0 if abs(v) < deadzone else v for v in (x, y, r))
        tilt = math.radians(p["MPC_MAN_TILT_MAX"])
        yawspeed = r * math.radians(p["MPC_MAN_Y_MAX"])
        if self.mode is FlightMode.ALTCTL:
            climb = 0.0 if abs(z - 0.5) < deadzone else (0.5 - z) * 2.0  # down positive
            if climb == 0.0:
                vz = max(
                    -p["MPC_Z_VEL_MAX_UP"],
                    min(p["MPC_Z_VEL_MAX_DN"], p["MPC_Z_P"] * (self._hold[2] - state.position[2])),
                )
            else:
                vz = climb * (p["MPC_Z_VEL_MAX_UP"] if climb < 0 else p["MPC_Z_VEL_MAX_DN"])
                self._hold = (state.position[0], state.position[1], state.position[2])
            wants_to_climb, descending = vz < -0.2, vz > 0.1
        else:
            thrust = self._throttle(z)
            wants_to_climb, descending = thrust > p["MPC_THR_HOVER"], thrust < p["MPC_THR_HOVER"]
        if self.landed and not wants_to_climb:
            self.controller.reset()
            self._yaw_sp = state.euler[2]
            thrusts = [0.0, 0.0, 0.0, 0.0]
            self.controller.collective = 0.0
        else:
            self._yaw_sp = wrap_pi(self._yaw_sp + yawspeed * self.dt)
            roll, pitch = y * tilt, -x * tilt  # stick forward: nose down
            if self.mode is FlightMode.ALTCTL:
                thrusts = self.controller.tilt_step(state, roll, pitch, self._yaw_sp, vz, yawspeed)
            elif self.mode is FlightMode.ACRO:
                rates = (y * math.radians(p["MC_ACRO_R_MAX"]), x * math.radians(p["MC_ACRO_P_MAX"]),
                         r * math.radians(p["MC_ACRO_Y_MAX"]))  # fmt: skip
                thrusts = self.controller.rates_step(state, rates, thrust)
                self.controller.collective = thrust
            else:
                q = quat_from_euler(roll, pitch, self._yaw_sp)
                thrusts = self.controller.attitude_step(state, q, thrust, yawspeed)
                self.controller.collective = thrust
        self._thrusts = thrusts
        self._update_landed(state, wants_to_climb, descending=descending)
        self.esc = esc_from_thrust(thrusts) if self.armed else [0.0] * 4
        return self.esc

    def _update_landed(self, s: VehicleState, wants_to_climb: bool, descending: bool | None = None) -> None:
        p = self.params
        if self.landed:
            if wants_to_climb and (s.position[2] < -0.3 or s.velocity[2] < -0.3):
                self.landed = False
                if not self._took_off:
                    self.takeoff_time_us = self.time_us
                self._took_off = True
                self.say(Severity.INFO, "Takeoff detected")  # PX4's commander says so
                self._land_candidate_us = None
            elif (
                p["COM_DISARM_PRFLT"] > 0
                and not self._took_off
                and self.time_us - self._arm_time_us > p["COM_DISARM_PRFLT"] * 1e6
            ):
                self.disarm(reason="auto preflight disarming")
            elif (
                p["COM_DISARM_LAND"] >= 0
                and self._took_off
                and self.time_us - self._landed_since_us > p["COM_DISARM_LAND"] * 1e6
            ):
                self.disarm(reason="auto disarm on land")
            return
        low_thrust = self.controller.collective < 0.6 * p["MPC_THR_HOVER"] or self.mode is FlightMode.LAND
        still = abs(s.velocity[2]) < 0.15 and math.hypot(s.velocity[0], s.velocity[1]) < 0.5
        descending_wanted = not wants_to_climb and (
            self.controller.velocity_sp[2] > 0.1 if descending is None else descending
        )
        if still and low_thrust and descending_wanted:
            if self._land_candidate_us is None:
                self._land_candidate_us = self.time_us
            elif self.time_us - self._land_candidate_us > 500_000:
                self.landed = True
                self._landed_since_us = self.time_us
                self._land_candidate_us = None
                self.say(Severity.INFO, "Landing detected")
                if self.mode in (FlightMode.LAND, FlightMode.RTL):
                    self._enter(FlightMode.HOLD)
                    self._hold = (s.position[0], s.position[1], s.position[2])
                elif self.mode is FlightMode.MISSION and self._flying_item(Cmd.NAV_LAND):
                    self._advance_item()  # a land item is reached on touchdown: the mission is done
        else:
            self._land_candidate_us = None

    # ------------------------------------------------------------------ failsafes

    def _check_failsafes(self, s: VehicleState) -> None:
        p = self.params
        if self.mode is FlightMode.OFFBOARD and not self._offboard_fresh():
            action = int(p["COM_OBL_RC_ACT"])
            self._failsafe_action(
                {
                    0: "POSCTL",
                    1: "POSCTL",
                    2: "POSCTL",
                    3: "RTL",
                    4: "LAND",
                    5: "HOLD",
                    6: "TERM",
                    7: "DISARM",
                }[action],
                "offboard signal lost",
            )

        # Manual control lost in a mode flown from the sticks: PX4's RC-loss failsafe (NAV_RCL_ACT Return).
        if self.mode in STICK_MODES and not self._manual_fresh():
            self._failsafe_action("RTL", "manual control lost")

        # Global position (GPS): lost for COM_POS_FS_DELAY in a mode that needs it, PX4 without RC descends.
        if self.faults.gps_off:
            if self._gps_lost_us is None:
                self._gps_lost_us = self.time_us
                self.say(Severity.CRITICAL, "GPS fix lost")
            lost_s = (self.time_us - self._gps_lost_us) / 1e6
            if lost_s >= p["COM_POS_FS_DELAY"] and not self.landed and self.mode is not FlightMode.LAND:
                self._failsafe_action("LAND", "no global position")
        elif self._gps_lost_us is not None:
            self._gps_lost_us = None
            self.say(Severity.INFO, "GPS fix regained")

        # Battery: warn at low, act at critical and emergency (COM_LOW_BAT_ACT).
        charge = s.battery_charge
        stage = (
            3
            if charge < p["BAT_EMERGEN_THR"]
            else 2
            if charge < p["BAT_CRIT_THR"]
            else 1
            if charge < p["BAT_LOW_THR"]
            else 0
        )
        if stage > self._battery_stage:
            self._battery_stage = stage
            act = int(p["COM_LOW_BAT_ACT"])
            if stage == 1:
                self.say(Severity.WARNING, f"Low battery level ({charge:.0%})")
            elif stage == 2:
                self.say(Severity.CRITICAL, f"Critical battery level ({charge:.0%})")
                if not self.landed and act in (2, 3):
                    self._failsafe_action("RTL" if act == 3 else "LAND", "critical battery")
            elif stage == 3:
                self.say(Severity.EMERGENCY, f"Emergency battery level ({charge:.0%})")
                if not self.landed and act in (2, 3):
                    self._failsafe_action("LAND", "emergency battery")

        # Geofence: a cylinder around home (GF_MAX_HOR_DIST, GF_MAX_VER_DIST).
        hor, ver = p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]
        hn, he, hd = self.home_ned
        dist = math.hypot(s.position[0] - hn, s.position[1] - he)
        height = hd - s.position[2]
        zone = zone_breach(self.fence_zones, s.position[0], s.position[1]) if self.fence_zones else None
        breach = (hor > 0 and dist > hor) or (ver > 0 and height > ver) or zone is not None
        if breach and not self._fence_breached and not self.landed:
            self._fence_breached = True
            what = (
                f"horizontal {dist:.0f} m > {hor:g} m"
                if hor > 0 and dist > hor
                else f"height {height:.0f} m > {ver:g} m"
                if ver > 0 and height > ver
                else str(zone)
            )
            action = int(p["GF_ACTION"])
            self.say(Severity.CRITICAL, f"Geofence breached: {what}")
            self._failsafe_action(
                {0: "NONE", 1: "NONE", 2: "HOLD", 3: "RTL", 4: "TERM", 5: "LAND"}[action], "geofence breached"
            )
        elif not breach:
            self._fence_breached = False

    def _failsafe_action(self, action: str, reason: str) -> None:
        if action == "NONE":
            return
        if action == "TERM":
            self.say(Severity.EMERGENCY, f"Failsafe: {reason}, terminating")
            if self.terminate() is CommandResult.ACCEPTED:
                return
            action = "LAND"  # the circuit breaker holds termination off: land instead
        if action == "DISARM":
            self.say(Severity.EMERGENCY, f"Failsafe: {reason}, disarming")
            self.disarm(force=True, reason="failsafe")
            return
        mode = {
            "POSCTL": FlightMode.POSCTL,
            "RTL": FlightMode.RTL,
            "LAND": FlightMode.LAND,
            "HOLD": FlightMode.HOLD,
        }[action]
        if self.landed and mode is not FlightMode.HOLD:
            mode = FlightMode.HOLD
        self._enter(mode)
        self.say(Severity.WARNING, f"Failsafe: {reason}, activating {mode.label}")

    # ------------------------------------------------------------------ setpoints per mode

    def _setpoint(self, s: VehicleState) -> tuple[TrajectorySetpoint, float | None]:
        mode = self.mode
        if mode is FlightMode.POSCTL:
            return self._posctl_setpoint(s), None
        if mode is FlightMode.HOLD:
            return TrajectorySetpoint(position=self._hold), None
        if mode is FlightMode.ORBIT:
            return self._orbit_setpoint(s), None
        if mode is FlightMode.FOLLOW:
            return self._follow_setpoint(s), None
        if mode is FlightMode.TAKEOFF:
            return self._takeoff_setpoint(s), None
        if mode is FlightMode.LAND:
            return self._land_setpoint(s, self._land_xy), None
        if mode is FlightMode.RTL:
            return self._rtl_setpoint(s)
        if mode is FlightMode.MISSION:
            return self._mission_setpoint(s)
        return self._offboard_setpoint(s), None

    def _climb_to(self, s: VehicleState, xy: tuple[float, float], down: float) -> TrajectorySetpoint:
        p = self.params
        vz = p["MPC_Z_P"] * (down - s.position[2])
        vz = max(-p["MPC_TKO_SPEED"], min(p["MPC_Z_VEL_MAX_DN"], vz))
        return TrajectorySetpoint(position=(xy[0], xy[1], NAN), velocity=(NAN, NAN, vz))

    def _takeoff_setpoint(self, s: VehicleState) -> TrajectorySetpoint:
        if abs(s.position[2] - self._takeoff_alt) < 0.3 and not self.landed:
            self.say(Severity.INFO, "Takeoff finished, holding")
            self._enter(FlightMode.HOLD)
            self._hold = (self._hold[0], self._hold[1], self._takeoff_alt)
            return TrajectorySetpoint(position=self._hold)
        return self._climb_to(s, (self._hold[0], self._hold[1]), self._takeoff_alt)

    def _land_setpoint(self, s: VehicleState, xy: tuple[float, float]) -> TrajectorySetpoint:
        p = self.params
        height = -s.position[2]
        vz = p["MPC_LAND_SPEED"] if height < p["MPC_LAND_ALT1"] else p["MPC_Z_VEL_MAX_DN"]
        return TrajectorySetpoint(position=(xy[0], xy[1], NAN), velocity=(NAN, NAN, vz))

    def _posctl_setpoint(self, s: VehicleState) -> TrajectorySetpoint:
        m = self._manual
        if m is None or not self._manual_fresh():
            return TrajectorySetpoint(position=self._hold)
        x, y, z, r = m
        deadzone = 0.05
        x = 0.0 if abs(x) < deadzone else x
        y = 0.0 if abs(y) < deadzone else y
        vz = 0.0 if abs(z - 0.5) < deadzone else (0.5 - z) * 2.0
        r = 0.0 if abs(r) < deadzone else r
        if x == y == vz == r == 0.0:
            return TrajectorySetpoint(position=self._hold)
        yaw = s.euler[2]
        c, sn = math.cos(yaw), math.sin(yaw)
        vx, vy = x * MANUAL_VEL_MAX, y * MANUAL_VEL_MAX
        vz_lim = self.params["MPC_Z_VEL_MAX_UP"] if vz < 0 else self.params["MPC_Z_VEL_MAX_DN"]
        yawspeed = r * math.radians(self.params["MPC_MAN_Y_MAX"])
        self._yaw_sp = wrap_pi(self._yaw_sp + yawspeed * self.dt)
        self._hold = (s.position[0], s.position[1], s.position[2])
        return TrajectorySetpoint(
            velocity=(c * vx - sn * vy, sn * vx + c * vy, vz * vz_lim), yawspeed=yawspeed
        )

    def _offboard_setpoint(self, s: VehicleState) -> TrajectorySetpoint:
        sp = self.offboard
        assert sp is not None  # OFFBOARD is only entered with a fresh setpoint
        yaw = s.euler[2]
        body = sp.frame is OffboardFrame.BODY_NED
        pos = sp.position or (NAN, NAN, NAN)
        if body and sp.position is not None:  # PX4 rotates body-frame setpoints by heading only
            pos = (*self._body_to_ned(pos)[:2], pos[2])
        vel = (
            (NAN, NAN, NAN)
            if sp.velocity is None
            else (self._body_to_ned(sp.velocity) if body else sp.velocity)
        )
        yawspeed = 0.0
        if sp.yaw is not None:
            self._yaw_sp = wrap_pi(sp.yaw + yaw) if body else wrap_pi(sp.yaw)
        elif sp.yaw_rate is not None:
            limit = math.radians(self.params["MC_YAWRATE_MAX"])
            yawspeed = max(-limit, min(limit, sp.yaw_rate))
            self._yaw_sp = wrap_pi(self._yaw_sp + yawspeed * self.dt)
            # never let the setpoint run away from a yaw the vehicle cannot follow
            err = wrap_pi(self._yaw_sp - yaw)
            if abs(err) > 0.5:
                self._yaw_sp = wrap_pi(yaw + math.copysign(0.5, err))
        return TrajectorySetpoint(position=pos, velocity=vel, yawspeed=yawspeed)

    def _follow_setpoint(self, s: VehicleState) -> TrajectorySetpoint:
        """PX4's Follow Me: FLW_TGT_DST from the (smoothed) target at FLW_TGT_FA from its course, FLW_TGT_HT
        above home, the nose on the target, its velocity fed forward (capped by FLW_TGT_MAX_VEL); Hold where
        it is while no target has come for FOLLOW_TARGET_TIMEOUT_US."""
        p, t = self.params, self.follow_target
        if t is None or self.time_us - t.received_us > FOLLOW_TARGET_TIMEOUT_US:
            if t is not None and not self._follow_lost_said:
                self._follow_lost_said = True
                self.say(Severity.WARNING, "Follow Me: target lost, holding")
                self._latch_hold()
            self._follow_filtered = None
            return TrajectorySetpoint(position=self._hold)
        f = self._follow_filtered or t.position
        k = min(1.0, self.dt / max(p["FLW_TGT_RS"] * 5.0, self.dt))  # RS 0.1: a 0.5 s time constant
        f = tuple(f[i] + k * (t.position[i] - f[i]) for i in range(3))
        self._follow_filtered = f
        vn, ve = (v if math.isfinite(v) else 0.0 for v in t.velocity)
        if math.hypot(vn, ve) > 0.5:
            self._follow_course = math.atan2(ve, vn)
        angle = self._follow_course + math.radians(p["FLW_TGT_FA"])
        dist = p["FLW_TGT_DST"]
        n, e = f[0] + dist * math.cos(angle), f[1] + dist * math.sin(angle)
        if int(p["FLW_TGT_ALT_M"]) == 2:
            down = f[2] - p["FLW_TGT_HT"]
        else:
            down = self.home_ned[2] - p["FLW_TGT_HT"]
        self._yaw_towards(s, (f[0], f[1]))
        cap = p["FLW_TGT_MAX_VEL"]
        speed = math.hypot(vn, ve)
        if speed > cap > 0:
            vn, ve = vn * cap / speed, ve * cap / speed
        return TrajectorySetpoint(position=(n, e, down), velocity=(vn, ve, NAN))

    def _orbit_setpoint(self, s: VehicleState) -> TrajectorySetpoint:
        """Tangential speed along the circle, a radial correction onto it, the orbit's height; the nose as
        ORBIT_YAW_BEHAVIOUR asks (0 at the centre, 1 the first heading, 3 along the circle)."""
        o = self.orbit_sp
        assert o is not None  # ORBIT is only entered with an orbit
        dn, de = s.position[0] - o.north, s.position[1] - o.east
        dist = math.hypot(dn, de)
        un, ue = (dn / dist, de / dist) if dist > 0.1 else (1.0, 0.0)
        sign = 1.0 if o.clockwise else -1.0  # clockwise seen from above: north towards east
        tn, te = -ue * sign, un * sign
        radial = max(-self.params["MPC_XY_CRUISE"], min(self.params["MPC_XY_CRUISE"], o.radius - dist))
        vn, ve = tn * o.speed + un * radial, te * o.speed + ue * radial
        if o.yaw_behaviour == 0:
            self._yaw_towards(s, (o.north, o.east))
        elif o.yaw_behaviour == 1:
            self._yaw_sp = o.heading
        elif o.yaw_behaviour == 3:
            self._yaw_towards(s, (s.position[0] + 10.0 * tn, s.position[1] + 10.0 * te))
        return TrajectorySetpoint(position=(NAN, NAN, o.down), velocity=(vn, ve, NAN))

    def _yaw_towards(self, s: VehicleState, target: tuple[float, float]) -> None:
        dn, de = target[0] - s.position[0], target[1] - s.position[1]
        if math.hypot(dn, de) > 2.0:
            desired = math.atan2(de, dn)
            step = math.radians(self.params["MPC_YAWRAUTO_MAX"]) * self.dt
            err = wrap_pi(desired - self._yaw_sp)
            self._yaw_sp = wrap_pi(self._yaw_sp + max(-step, min(step, err)))

    def _rtl_setpoint(self, s: VehicleState) -> tuple[TrajectorySetpoint, float | None]:
        p = self.params
        phase = self._rtl_phase
        hn, he, hd = self.home_ned
        if phase is RtlPhase.CLIMB:
            if s.position[2] <= self._rtl_alt + 0.5:
                self._rtl_phase = RtlPhase.RETURN
            return self._climb_to(s, (self._hold[0], self._hold[1]), self._rtl_alt), None
        if phase is RtlPhase.RETURN:
            self._yaw_towards(s, (hn, he))
            if math.hypot(s.position[0] - hn, s.position[1] - he) < p["NAV_ACC_RAD"]:
                self._rtl_phase = RtlPhase.DESCEND
                self._rtl_alt = max(self._rtl_alt, hd - p["RTL_DESCEND_ALT"])
            return TrajectorySetpoint(position=(hn, he, self._rtl_alt)), p["MPC_XY_CRUISE"]
        if phase is RtlPhase.DESCEND:
            down = max(self._rtl_alt, hd - p["RTL_DESCEND_ALT"])
            if abs(s.position[2] - down) < 0.5:
                self._rtl_phase = RtlPhase.LOITER
                self._phase_since_us = self.time_us
            return TrajectorySetpoint(position=(hn, he, down)), p["MPC_XY_CRUISE"]
        if phase is RtlPhase.LOITER:
            delay = p["RTL_LAND_DELAY"]
            if delay >= 0 and self.time_us - self._phase_since_us >= delay * 1e6:
                self._rtl_phase = RtlPhase.LAND
            return TrajectorySetpoint(position=(hn, he, s.position[2])), None
        return self._land_setpoint(s, (hn, he)), None

    # ------------------------------------------------------------------ mission

    def _item_target(self, item: MissionItem) -> Vec3:
        here = self._here()
        if item.has_position:
            n, e, _ = self.home.to_ned(item.lat_deg, item.lon_deg, self.home.alt_m)
        else:
            n, e = here[0], here[1]
        if item.frame in (Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_RELATIVE_ALT_INT):
            d = self.home_ned[2] - item.z
        else:
            d = self.home.alt_m - item.z
        return (n, e, d)

    def _mission_infeasible(self) -> str | None:
        """Why the mission cannot be flown (PX4's feasibility check): a position out of the range every
        setpoint is held to, MAX_SETPOINT_DISTANCE_M from home and MIN_HEIGHT_M..MAX_HEIGHT_M above it."""
        for i, item in enumerate(self.missions[MissionType.MISSION]):
            if item.command not in POSITION_COMMANDS or not item.has_position:
                continue  # RTL, speed changes, a take-off or landing "here": nothing to range-check
            n, e, d = self._item_target(item)
            if math.hypot(n, e) > MAX_SETPOINT_DISTANCE_M:
                return f"item {i} is {math.hypot(n, e) / 1000:.0f} km from home"
            if not MIN_HEIGHT_M <= -d <= MAX_HEIGHT_M:
                return f"item {i} is {-d:.0f} m above home"
        return None

    def _start_item(self) -> None:
        self._item_arrived_us = None
        self._mission_takeoff_done = False
        self._mission_climb = None
        items = self.missions[MissionType.MISSION]
        if self.mission_current < len(items):
            item = items[self.mission_current]
            if item.command == Cmd.NAV_LAND:
                self._land_xy = self._item_target(item)[:2]
            elif item.command == Cmd.NAV_RETURN_TO_LAUNCH:
                self._enter_rtl_phases()

    def _enter_rtl_phases(self) -> None:
        here = self._here()
        self._latch_hold()
        self._rtl_phase = RtlPhase.CLIMB
        hn, he, hd = self.home_ned
        self._rtl_alt = min(here[2], hd - self.params["RTL_RETURN_ALT"])
        if math.hypot(here[0] - hn, here[1] - he) < self.params["NAV_ACC_RAD"]:
            self._rtl_phase = RtlPhase.DESCEND  # already home: no climb
            self._rtl_alt = here[2]

    def _flying_item(self, command: int) -> bool:
        items = self.missions[MissionType.MISSION]
        return (
            not self.mission_finished
            and self.mission_current < len(items)
            and (items[self.mission_current].command == command)
        )

    def _advance_item(self) -> None:
        items = self.missions[MissionType.MISSION]
        self.reached.append(self.mission_current)
        if self.mission_current + 1 >= len(items):
            self.mission_finished = True
            self.say(Severity.INFO, "Mission finished, loitering")
            self._enter(FlightMode.HOLD)
            return
        self.mission_current += 1
        self._start_item()

    def _mission_setpoint(self, s: VehicleState) -> tuple[TrajectorySetpoint, float | None]:
        p = self.params
        items = self.missions[MissionType.MISSION]
        if self.mission_finished or self.mission_current >= len(items):
            return TrajectorySetpoint(position=self._hold), None
        item = items[self.mission_current]
        cmd = item.command
        speed = self._mission_speed or p["MPC_XY_CRUISE"]
        if cmd == Cmd.DO_LAND_START:  # a marker: where DO_LAND_START jumps to
            self._advance_item()
            return TrajectorySetpoint(position=self._here()), speed
        if cmd == Cmd.DO_CHANGE_SPEED:
            if item.param2 > 0:
                self._mission_speed = item.param2
            self._advance_item()
            return TrajectorySetpoint(position=self._here()), speed
        if cmd in PAYLOAD_COMMANDS:  # done at once, in passing (the endpoint points the gimbal)
            self.payload_commands.append(item)
            self._advance_item()
            return TrajectorySetpoint(position=self._here()), speed
        if cmd == Cmd.NAV_LAND:
            return self._land_setpoint(s, self._land_xy), None
        if cmd == Cmd.NAV_RETURN_TO_LAUNCH:
            return self._rtl_setpoint(s)
        target = self._item_target(item)
        if cmd == Cmd.NAV_TAKEOFF or (self.landed and not self._mission_takeoff_done):
            # PX4 takes off vertically before flying a mission that starts on the ground.
            if self._mission_climb is None:
                down = target[2] if cmd == Cmd.NAV_TAKEOFF or target[2] < -1.0 else -p["MIS_TAKEOFF_ALT"]
                self._mission_climb = (s.position[0], s.position[1], down)
            n, e, down = self._mission_climb
            if not self.landed and abs(s.position[2] - down) < p["NAV_MC_ALT_RAD"]:
                self._mission_takeoff_done = True
                self._mission_climb = None
                if cmd == Cmd.NAV_TAKEOFF:
                    self._advance_item()
                return TrajectorySetpoint(position=(n, e, down)), speed
            return self._climb_to(s, (n, e), down), speed
        self._yaw_towards(s, (target[0], target[1]))
        dist = math.hypot(target[0] - s.position[0], target[1] - s.position[1])
        accept = item.param2 if cmd == Cmd.NAV_WAYPOINT and item.param2 > 0 else p["NAV_ACC_RAD"]
        arrived = dist < accept and abs(target[2] - s.position[2]) < p["NAV_MC_ALT_RAD"]
        if arrived and self._item_arrived_us is None:
            self._item_arrived_us = self.time_us
        if self._item_arrived_us is not None and cmd != Cmd.NAV_LOITER_UNLIM and item.autocontinue:
            hold_s = item.param1 if math.isfinite(item.param1) else 0.0
            if self.time_us - self._item_arrived_us >= hold_s * 1e6:
                self._advance_item()
        return TrajectorySetpoint(position=target), speed
