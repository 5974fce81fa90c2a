"""The command handlers: COMMAND_LONG / COMMAND_INT, one method per MAV_CMD (the COMMANDS table), and the
other messages that command the vehicle (SET_MODE, offboard setpoints, MANUAL_CONTROL, gimbal, TIMESYNC).

Bad parameters get MAVLink's refusal (DENIED); a command the autopilot does not know, UNSUPPORTED."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from skytrack.service.autopilot import (
    FORCE_MAGIC,
    AttitudeSetpoint,
    Autopilot,
    CommandResult,
    OffboardFrame,
    OffboardSetpoint,
    OffboardSetpointError,
    Severity,
)
from skytrack.service.calibration import is_cancel, kind_of
from skytrack.service.identity import MSG_ID_AVAILABLE_MODES, available_modes, protocol_version
from skytrack.service.modes import FlightMode
from skytrack.sim.camera import Gimbal
from skytrack.sim.faults import CAMERA_FAILURES, CAMERA_UNIT, MOTORS, Faults

M = mavlink

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (POSITION_TARGET_TYPEMASK)
IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11
# type_mask bits of SET_ATTITUDE_TARGET (ATTITUDE_TARGET_TYPEMASK)
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_BODY_YAW_RATE = 1, 2, 4
IGNORE_THROTTLE = 64
IGNORE_ATTITUDE = 128

Params = tuple[float, ...]  # param1 .. param7; COMMAND_INT's x, y as degrees (NaN when both are 0), z as AMSL


class CommandHandlers:
    """Mixed into MavlinkEndpoint, which provides `mav`, `send` and the telemetry's builders and intervals."""

    autopilot: Autopilot
    gimbal: Gimbal | None
    faults: Faults | None
    mav: mavlink.MAVLink

    def _ack(self, msg: mavlink.MAVLink_message, result: int) -> None:
        self.send(
            self.mav.command_ack_encode(
                msg.command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command_long(self, msg: mavlink.MAVLink_message) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._ack(msg, self._command(msg.command, params))

    def _location(self, x: int, y: int, z: float, frame: int) -> tuple[float, float, float]:
        """COMMAND_INT's or a mission item's x, y, z as latitude and longitude in degrees (NaN when both
        are 0: here) and the altitude AMSL (a relative altitude above home made absolute)."""
        nan = float("nan")
        lat, lon = (nan, nan) if x == 0 and y == 0 else (x * 1e-7, y * 1e-7)
        if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return lat, lon, z + self.autopilot.home_global[2]
        return lat, lon, z

    def _on_command_int(self, msg: mavlink.MAVLink_message) -> None:
        relative = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        absolute = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
        if msg.command == M.MAV_CMD_DO_REPOSITION and msg.frame not in relative + absolute:
            self._ack(msg, CommandResult.UNSUPPORTED)
            return
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            *self._location(msg.x, msg.y, msg.z, msg.frame),
        )
        self._ack(msg, self._command(msg.command, params))

    def _mission_payload_command(self, item) -> None:
        """A mission's gimbal or region-of-interest item, run as the command it is (the camera's own items
        change nothing: the simulated camera streams all the time)."""
        if item.command in (M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_CMD_DO_SET_ROI):  # x, y, z: a location
            rest = self._location(item.x, item.y, item.z, item.frame)
        else:  # params 5, 6 as they are (the gimbal manager's flags, ...)
            rest = (float(item.x), float(item.y), item.z)
        result = self._command(item.command, (item.param1, item.param2, item.param3, item.param4, *rest))
        if result not in (CommandResult.ACCEPTED, CommandResult.UNSUPPORTED):
            self.autopilot.say(
                Severity.WARNING, f"Mission item {item.seq} (command {item.command}): {result.name}"
            )

    def _command(self, command: int, p: Params) -> CommandResult:
        handler = COMMANDS.get(command)
        return CommandResult.UNSUPPORTED if handler is None else handler(self, p)

    def _arm_disarm(self, p: Params) -> CommandResult:
        if p[0] not in (0.0, 1.0):
            return CommandResult.DENIED
        force = int(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False
        return self.autopilot.arm(force) if p[0] == 1.0 else self.autopilot.disarm(force)

    def _do_set_mode(self, p: Params) -> CommandResult:
        ap = self.autopilot
        if not all(math.isfinite(v) for v in p[:3]) or not (int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return CommandResult.DENIED
        mode = FlightMode.from_px4(int(p[1]), int(p[2]))
        if mode is None:
            ap.say(Severity.CRITICAL, f"Unsupported mode {int(p[1])}/{int(p[2])}")
            return CommandResult.UNSUPPORTED
        return ap.set_mode(mode)

    def _takeoff(self, p: Params) -> CommandResult:
        return self.autopilot.takeoff(p[6])

    def _land(self, p: Params) -> CommandResult:
        return self.autopilot.land()

    def _return_to_launch(self, p: Params) -> CommandResult:
        return self.autopilot.return_to_launch()

    def _loiter_unlimited(self, p: Params) -> CommandResult:
        return self.autopilot.set_mode(FlightMode.HOLD)

    def _reposition(self, p: Params) -> CommandResult:
        return self.autopilot.reposition(p[4], p[5], p[6])

    def _mission_start(self, p: Params) -> CommandResult:
        ap = self.autopilot
        first = int(p[0]) if math.isfinite(p[0]) else 0
        if first > 0 and ap.set_mission_current(first) is not CommandResult.ACCEPTED:
            return CommandResult.DENIED
        return ap.set_mode(FlightMode.MISSION)

    def _set_mission_current(self, p: Params) -> CommandResult:
        if not math.isfinite(p[0]):
            return CommandResult.DENIED
        return self.autopilot.set_mission_current(int(p[0]))

    def _change_speed(self, p: Params) -> CommandResult:
        ap = self.autopilot
        if not (math.isfinite(p[1]) and 0 < p[1] <= ap.params["MPC_XY_VEL_MAX"]):
            return CommandResult.DENIED
        ap.params.set("MPC_XY_CRUISE", max(3.0, p[1]))
        ap.params_changed()
        return CommandResult.ACCEPTED

    def _flight_termination(self, p: Params) -> CommandResult:
        if not math.isfinite(p[0]):
            return CommandResult.DENIED
        return self.autopilot.terminate() if p[0] > 0.5 else CommandResult.ACCEPTED

    def _inject_failure(self, p: Params) -> CommandResult:
        """PX4's failure injection, behind SYS_FAILURE_EN: motors off or back on (instance 1..4, 0 all),
        the battery empty or back to normal, the GPS without a fix or back, and the camera's frames
        (skytrack's unit CAMERA_UNIT, sim/faults.py); other units and failure types are UNSUPPORTED, as
        PX4 answers those its simulation does not model."""
        ap = self.autopilot
        if int(ap.params["SYS_FAILURE_EN"]) != 1:
            ap.say(Severity.CRITICAL, "Failure injection disabled")
            return CommandResult.DENIED
        if not all(math.isfinite(v) for v in p[:3]) or self.faults is None:
            return CommandResult.DENIED if self.faults is not None else CommandResult.UNSUPPORTED
        unit, kind, instance = (int(round(v)) for v in p[:3])
        if unit == CAMERA_UNIT:  # skytrack's unit for the camera's frames: every failure type but WRONG
            if kind not in CAMERA_FAILURES:
                return CommandResult.UNSUPPORTED
            self.faults.camera = kind
            name = "ok" if kind == M.FAILURE_TYPE_OK else M.enums["FAILURE_TYPE"][kind].name[13:].lower()
            ap.say(Severity.WARNING, f"Failure injected: camera frames {name}")
            return CommandResult.ACCEPTED
        if kind not in (M.FAILURE_TYPE_OK, M.FAILURE_TYPE_OFF):
            return CommandResult.UNSUPPORTED
        off = kind == M.FAILURE_TYPE_OFF
        if unit == M.FAILURE_UNIT_SYSTEM_MOTOR:
            if not 0 <= instance <= MOTORS:
                return CommandResult.DENIED
            self.faults.set_motors(instance, off)
            which = "all motors" if instance == 0 else f"motor {instance}"
            ap.say(Severity.WARNING, f"Failure injected: {which} {'off' if off else 'ok'}")
            return CommandResult.ACCEPTED
        if unit == M.FAILURE_UNIT_SENSOR_GPS:
            self.faults.gps_off = off
            ap.say(Severity.WARNING, f"Failure injected: GPS {'off' if off else 'ok'}")
            return CommandResult.ACCEPTED
        if unit == M.FAILURE_UNIT_SYSTEM_BATTERY:
            self.faults.battery_empty = off
            ap.say(Severity.WARNING, f"Failure injected: battery {'empty' if off else 'ok'}")
            return CommandResult.ACCEPTED
        return CommandResult.UNSUPPORTED

    def _motor_test(self, p: Params) -> CommandResult:
        """MAV_CMD_DO_MOTOR_TEST as PX4: motor param1 (1-based), throttle type 0 (percent) only, param3
        percent, param4 timeout (s, at most 3), one motor at a time (param5 count <= 1)."""
        if not all(math.isfinite(v) for v in p[:5]):
            return CommandResult.DENIED
        motor, kind, count = int(p[0] + 0.5) - 1, int(p[1] + 0.5), int(p[4] + 0.5)
        if kind != M.MOTOR_TEST_THROTTLE_PERCENT or count > 1:
            return CommandResult.UNSUPPORTED
        if not 0 <= motor < MOTORS:
            return CommandResult.DENIED
        value = min(max(p[2] / 100.0, 0.0), 1.0)
        return self.autopilot.test_motor(motor, value if value > 0 else -1.0, p[3])

    def _actuator_test(self, p: Params) -> CommandResult:
        """MAV_CMD_ACTUATOR_TEST as PX4 (QGroundControl's motor sliders): param1 value -1..1 (NaN: off),
        param2 timeout (s; <= 0 releases), param5 the output function (1..: motor, or 1101.. PX4's own)."""
        if not (math.isfinite(p[1]) and math.isfinite(p[4])):
            return CommandResult.DENIED
        function = int(p[4] + 0.5)
        motor = function - 1 if function < 1000 else function - 1101
        if not 0 <= motor < MOTORS:
            return CommandResult.UNSUPPORTED
        if p[1] <= 0 or not math.isfinite(p[0]):
            return self.autopilot.test_motor(motor, -1.0, 0.0)
        return self.autopilot.test_motor(motor, min(max(p[0], 0.0), 1.0), p[1])

    def _set_home(self, p: Params) -> CommandResult:
        use_current = math.isfinite(p[0]) and p[0] > 0.5
        return self.autopilot.set_home(p[4], p[5], p[6], use_current)

    def _orbit(self, p: Params) -> CommandResult:
        return self.autopilot.orbit(p[0], p[1], p[2], p[4], p[5], p[6])

    def _set_roi_location(self, p: Params) -> CommandResult:
        return self.autopilot.set_roi(p[4], p[5], p[6])

    def _set_roi_none(self, p: Params) -> CommandResult:
        return self.autopilot.clear_roi()

    def _set_roi(self, p: Params) -> CommandResult:
        """The deprecated MAV_CMD_DO_SET_ROI, as PX4 still takes it: MAV_ROI_NONE or MAV_ROI_LOCATION."""
        if p[0] == M.MAV_ROI_NONE:
            return self.autopilot.clear_roi()
        if p[0] == M.MAV_ROI_LOCATION:
            return self.autopilot.set_roi(p[4], p[5], p[6])
        return CommandResult.UNSUPPORTED

    def _point_gimbal_at_roi(self) -> None:
        """While a region of interest is set, the camera looks at it (earth-fixed yaw, pitch down to it)."""
        ap, roi = self.autopilot, self.autopilot.roi
        if roi is None or self.gimbal is None or ap.state is None:
            return
        n, e, d = ap.state.position
        dn, de, dd = roi[0] - n, roi[1] - e, roi[2] - d
        self.gimbal.set_target(-math.atan2(dd, max(math.hypot(dn, de), 0.1)), math.atan2(de, dn), True)

    def _land_start(self, p: Params) -> CommandResult:
        return self.autopilot.land_start()

    def _pause_continue(self, p: Params) -> CommandResult:
        if p[0] not in (0.0, 1.0):
            return CommandResult.DENIED
        return self.autopilot.pause_continue(resume=p[0] == 1.0)

    def _request_protocol_version(self, p: Params) -> CommandResult:
        self.send(protocol_version())
        return CommandResult.ACCEPTED

    def _gimbal_pitchyaw(self, p: Params) -> CommandResult:
        flags = int(p[4]) if math.isfinite(p[4]) else 0
        return self._point_gimbal(
            math.radians(p[0]), math.radians(p[1]), bool(flags & M.GIMBAL_MANAGER_FLAGS_YAW_LOCK)
        )

    def _mount_control(self, p: Params) -> CommandResult:
        return self._point_gimbal(math.radians(p[0]), math.radians(p[2]), False)

    def _set_message_interval(self, p: Params) -> CommandResult:
        return self._set_interval(p[0], p[1])

    def _get_message_interval(self, p: Params) -> CommandResult:
        return self._message_interval(p[0])

    def _request_message(self, p: Params) -> CommandResult:
        if not math.isfinite(p[0]):
            return CommandResult.DENIED
        msgid = int(p[0])
        if msgid == MSG_ID_AVAILABLE_MODES:  # param2: the mode's index, 0 for all of them
            modes = available_modes(int(p[1]) if math.isfinite(p[1]) else -1)
            for message in modes:
                self.send(message)
            return CommandResult.ACCEPTED if modes else CommandResult.DENIED
        builder = self._builders.get(msgid)
        if builder is None:
            return CommandResult.UNSUPPORTED
        message = builder()
        if message is None:  # a message with nothing to say now (ORBIT_EXECUTION_STATUS with no orbit)
            return CommandResult.TEMPORARILY_REJECTED
        self.send(message)
        return CommandResult.ACCEPTED

    def _request_capabilities(self, p: Params) -> CommandResult:
        self.send(self._autopilot_version())
        return CommandResult.ACCEPTED

    def _get_home_position(self, p: Params) -> CommandResult:
        self.send(self._home_position())
        return CommandResult.ACCEPTED

    def _preflight_storage(self, p: Params) -> CommandResult:
        ap = self.autopilot
        if p[0] == 2.0 and not ap.armed:  # reset parameters to defaults
            ap.params.reset_all()
            ap.params_changed()
            return CommandResult.ACCEPTED
        return CommandResult.DENIED if ap.armed else CommandResult.UNSUPPORTED

    def _preflight_calibration(self, p: Params) -> CommandResult:
        """PX4's sensor calibration, simulated (service/calibration.py): disarmed only, one at a time."""
        ap = self.autopilot
        if is_cancel(p):
            ap.calibration.cancel()
            return CommandResult.ACCEPTED
        kind = kind_of(p)
        if kind is None:
            return CommandResult.UNSUPPORTED
        if ap.armed or ap.calibration.running:
            return CommandResult.TEMPORARILY_REJECTED
        ap.calibration.start(kind, ap.time_us)
        return CommandResult.ACCEPTED

    def _reboot_shutdown(self, p: Params) -> CommandResult:
        """param1 1 reboots the autopilot (the links stay); 0 does nothing; shutting down or the bootloader
        have no meaning for a simulation, UNSUPPORTED."""
        if p[0] == 0:
            return CommandResult.ACCEPTED
        if p[0] == 1:
            return self.autopilot.reboot()
        return CommandResult.UNSUPPORTED

    def _point_gimbal(self, pitch_rad: float, yaw_rad: float, yaw_lock: bool) -> CommandResult:
        if self.gimbal is None:
            return CommandResult.UNSUPPORTED
        # NaN keeps an axis where it is; infinities and nonsense angles are refused
        if math.isinf(pitch_rad) or math.isinf(yaw_rad) or (math.isnan(pitch_rad) and math.isnan(yaw_rad)):
            return CommandResult.DENIED
        if math.isfinite(pitch_rad) and abs(pitch_rad) > math.pi:
            return CommandResult.DENIED
        self.gimbal.set_target(pitch_rad, yaw_rad, yaw_lock)
        return CommandResult.ACCEPTED

    def _on_gimbal_manager_set_pitchyaw(self, msg: mavlink.MAVLink_message) -> None:
        self._point_gimbal(msg.pitch, msg.yaw, bool(msg.flags & M.GIMBAL_MANAGER_FLAGS_YAW_LOCK))

    def _on_set_mode(self, msg: mavlink.MAVLink_message) -> None:
        mode = FlightMode.from_custom_mode(msg.custom_mode)
        if mode is not None and msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.autopilot.set_mode(mode)

    def _on_set_position_target_local_ned(self, msg: mavlink.MAVLink_message) -> None:
        mask = msg.type_mask
        try:
            frame = OffboardFrame(msg.coordinate_frame)
        except ValueError:
            self._reject_setpoint(f"frame {msg.coordinate_frame} unsupported")
            return
        if not mask & IGNORE_ACC and (mask & IGNORE_POS == IGNORE_POS and mask & IGNORE_VEL == IGNORE_VEL):
            self._reject_setpoint("acceleration setpoints unsupported")
            return
        sp = OffboardSetpoint(
            frame=frame,
            position=None if mask & IGNORE_POS == IGNORE_POS else (msg.x, msg.y, msg.z),
            velocity=None if mask & IGNORE_VEL == IGNORE_VEL else (msg.vx, msg.vy, msg.vz),
            yaw=None if mask & IGNORE_YAW else msg.yaw,
            yaw_rate=None if mask & IGNORE_YAW_RATE else msg.yaw_rate,
        )
        try:
            self.autopilot.set_offboard_setpoint(sp)
        except OffboardSetpointError as exc:
            self._reject_setpoint(str(exc))

    def _on_set_attitude_target(self, msg: mavlink.MAVLink_message) -> None:
        """PX4's offboard attitude and body-rate control: an attitude quaternion (with the body yaw rate as
        feed-forward unless ignored), or body rates alone when the attitude is ignored (ignored axes 0)."""
        mask = msg.type_mask
        ap = self.autopilot
        rate_bits = (IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_BODY_YAW_RATE)
        rates_given = [not mask & bit for bit in rate_bits]
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        if mask & IGNORE_THROTTLE:
            last = ap.offboard_attitude
            thrust = last.thrust if last is not None else ap.params["MPC_THR_HOVER"]
        else:
            thrust = msg.thrust
        if not mask & IGNORE_ATTITUDE:
            ff = (0.0, 0.0, rates[2]) if rates_given[2] else None
            sp = AttitudeSetpoint(attitude=tuple(msg.q), rates=ff, thrust=thrust)
        elif any(rates_given):
            sp = AttitudeSetpoint(
                attitude=None, rates=tuple(r if given else 0.0 for r, given in zip(rates, rates_given)),
                thrust=thrust,
            )  # fmt: skip
        else:
            self._reject_setpoint("attitude and body rates both ignored")
            return
        try:
            ap.set_attitude_setpoint(sp)
        except OffboardSetpointError as exc:
            self._reject_setpoint(str(exc))

    _last_reject = 0.0

    def _reject_setpoint(self, why: str) -> None:
        now = time.monotonic()
        if now - self._last_reject > 1.0:  # at most one complaint a second
            self._last_reject = now
            self.autopilot.say(Severity.WARNING, f"Offboard setpoint dropped: {why}")

    def _on_manual_control(self, msg: mavlink.MAVLink_message) -> None:
        try:
            self.autopilot.set_manual_control(msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0, msg.r / 1000.0)
        except ValueError:
            pass

    def _on_follow_target(self, msg: mavlink.MAVLink_message) -> None:
        """FOLLOW_TARGET from a ground station (MAVSDK's follow_me, QGroundControl's): the target Follow Me
        flies after. Without a position (est_capabilities bit 0) it says nothing to follow."""
        if not msg.est_capabilities & 1:
            return
        vel = (msg.vel[0], msg.vel[1]) if msg.est_capabilities & 2 else (float("nan"), float("nan"))
        try:
            self.autopilot.set_follow_target(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt, *vel)
        except ValueError as exc:
            self._reject_setpoint(f"follow target: {exc}")

    def _on_timesync(self, msg: mavlink.MAVLink_message) -> None:
        if msg.tc1 == 0:
            self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))


COMMANDS: dict[int, Callable[[CommandHandlers, Params], CommandResult]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: CommandHandlers._arm_disarm,
    M.MAV_CMD_DO_SET_MODE: CommandHandlers._do_set_mode,
    M.MAV_CMD_NAV_TAKEOFF: CommandHandlers._takeoff,
    M.MAV_CMD_NAV_LAND: CommandHandlers._land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: CommandHandlers._return_to_launch,
    M.MAV_CMD_NAV_LOITER_UNLIM: CommandHandlers._loiter_unlimited,
    M.MAV_CMD_DO_REPOSITION: CommandHandlers._reposition,
    M.MAV_CMD_MISSION_START: CommandHandlers._mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: CommandHandlers._set_mission_current,
    M.MAV_CMD_DO_CHANGE_SPEED: CommandHandlers._change_speed,
    M.MAV_CMD_DO_FLIGHTTERMINATION: CommandHandlers._flight_termination,
    M.MAV_CMD_INJECT_FAILURE: CommandHandlers._inject_failure,
    M.MAV_CMD_DO_SET_HOME: CommandHandlers._set_home,
    M.MAV_CMD_DO_MOTOR_TEST: CommandHandlers._motor_test,
    M.MAV_CMD_ACTUATOR_TEST: CommandHandlers._actuator_test,
    M.MAV_CMD_DO_LAND_START: CommandHandlers._land_start,
    M.MAV_CMD_DO_ORBIT: CommandHandlers._orbit,
    M.MAV_CMD_DO_SET_ROI_LOCATION: CommandHandlers._set_roi_location,
    M.MAV_CMD_DO_SET_ROI_NONE: CommandHandlers._set_roi_none,
    M.MAV_CMD_DO_SET_ROI: CommandHandlers._set_roi,
    M.MAV_CMD_DO_PAUSE_CONTINUE: CommandHandlers._pause_continue,
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION: CommandHandlers._request_protocol_version,
    M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: CommandHandlers._gimbal_pitchyaw,
    M.MAV_CMD_DO_MOUNT_CONTROL: CommandHandlers._mount_control,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: CommandHandlers._set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: CommandHandlers._get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: CommandHandlers._request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: CommandHandlers._request_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: CommandHandlers._get_home_position,
    M.MAV_CMD_PREFLIGHT_STORAGE: CommandHandlers._preflight_storage,
    M.MAV_CMD_PREFLIGHT_CALIBRATION: CommandHandlers._preflight_calibration,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: CommandHandlers._reboot_shutdown,
}
