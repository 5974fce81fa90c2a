"""The telemetry streams: one builder per message, the rates (SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
REQUEST_MESSAGE) and the sending of whatever is due."""

from __future__ import annotations

import logging
import math
import struct

from pymavlink.dialects.v20 import common as mavlink

from skytrack.service.autopilot import Autopilot, CommandResult
from skytrack.service.component_metadata import MSG_ID_COMPONENT_METADATA, component_metadata
from skytrack.service.config import TelemetryConfig
from skytrack.service.identity import (
    MSG_ID_CURRENT_MODE,
    MSG_ID_PROTOCOL_VERSION,
    current_mode,
    custom_version_bytes,
    git_hash,
    protocol_version,
)
from skytrack.service.mission import MissionType
from skytrack.service.modes import FlightMode, MainMode
from skytrack.sim.camera import Gimbal
from skytrack.sim.geometry import quat_from_euler
from skytrack.sim.vehicle import VehicleState

M = mavlink
log = logging.getLogger("skytrack.mavlink")

PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # reports itself as PX4 v1.15.0
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | M.MAV_PROTOCOL_CAPABILITY_FTP
)
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)


def interval_of(rate_hz: float) -> float:
    return 1.0 / rate_hz if rate_hz > 0 else 0.0


class TelemetryStreams:
    """The endpoint's streams (mixed into MavlinkEndpoint, which provides `mav`, `send` and `sysid`)."""

    autopilot: Autopilot
    gimbal: Gimbal | None
    battery_cells: int
    sysid: int
    mav: mavlink.MAVLink

    def _init_streams(self, telemetry: TelemetryConfig, gimbal: Gimbal | None) -> None:
        self._intervals: dict[int, float] = {}
        self._default_intervals = {
            M.MAVLINK_MSG_ID_HEARTBEAT: interval_of(telemetry.heartbeat_hz),
            M.MAVLINK_MSG_ID_SYS_STATUS: interval_of(telemetry.sys_status_hz),
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: interval_of(telemetry.extended_sys_state_hz),
            M.MAVLINK_MSG_ID_ATTITUDE: interval_of(telemetry.attitude_hz),
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: interval_of(telemetry.attitude_quaternion_hz),
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: interval_of(telemetry.local_position_hz),
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: interval_of(telemetry.global_position_hz),
            M.MAVLINK_MSG_ID_GPS_RAW_INT: interval_of(telemetry.gps_raw_hz),
            M.MAVLINK_MSG_ID_HOME_POSITION: interval_of(telemetry.home_position_hz),
            M.MAVLINK_MSG_ID_BATTERY_STATUS: interval_of(telemetry.battery_status_hz),
            M.MAVLINK_MSG_ID_VFR_HUD: interval_of(telemetry.vfr_hud_hz),
            M.MAVLINK_MSG_ID_ALTITUDE: interval_of(telemetry.altitude_hz),
            M.MAVLINK_MSG_ID_MISSION_CURRENT: interval_of(telemetry.mission_current_hz),
            MSG_ID_CURRENT_MODE: interval_of(0.5),  # and on every change, as PX4 sends it
            M.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS: interval_of(2.0),  # only while orbiting
            M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: interval_of(1.0),  # PX4's SERVO_OUTPUT_RAW_0 at 1 Hz
        }
        if gimbal is not None:
            self._default_intervals[M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS] = interval_of(
                telemetry.gimbal_hz
            )
            self._default_intervals[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS] = interval_of(1.0)
        self._builders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            M.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            M.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            MSG_ID_PROTOCOL_VERSION: protocol_version,
            MSG_ID_CURRENT_MODE: lambda: current_mode(self.autopilot.mode),
            M.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS: self._orbit_status,
            M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._servo_output_raw,
            M.MAVLINK_MSG_ID_FLIGHT_INFORMATION: self._flight_information,
            MSG_ID_COMPONENT_METADATA: lambda: component_metadata(self._boot_ms()),
        }
        if gimbal is not None:
            self._builders[M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS] = self._gimbal_attitude
            self._builders[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS] = self._gimbal_manager_status
            self._builders[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION] = self._gimbal_manager_information
            self._builders[M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION] = self._gimbal_device_information
        self._next_due: dict[int, int] = {}
        self._last_mission_current: tuple[int, bool] | None = None
        self._last_mode: FlightMode | None = None
        self._stream_errors: set[int] = set()

    def _send_due_streams(self, now_us: int) -> None:
        """Each stream's message, where its interval has passed at sim time `now_us`; MISSION_CURRENT
        on change too."""
        ap = self.autopilot
        mc = (ap.mission_current, ap.mode is FlightMode.MISSION)
        if mc != self._last_mission_current:
            self._last_mission_current = mc
            self.send(self._mission_current())
        if ap.mode is not self._last_mode:
            self._last_mode = ap.mode
            self.send(current_mode(ap.mode))
        for msgid, default in self._default_intervals.items():
            interval = self._intervals.get(msgid, default)
            if interval <= 0:
                continue
            due = self._next_due.get(msgid, 0)
            if now_us >= due:
                self._next_due[msgid] = (
                    max(due + int(interval * 1e6), now_us) if due else now_us + int(interval * 1e6)
                )
                try:
                    message = self._builders[msgid]()
                    if message is not None:  # a stream with nothing to say now (no orbit)
                        self.send(message)
                except (ValueError, OverflowError, struct.error) as exc:  # a value the wire cannot carry
                    if msgid not in self._stream_errors:
                        self._stream_errors.add(msgid)
                        log.error("stream %d skipped: %s (logged once; the other streams go on)", msgid, exc)

    def _set_interval(self, msgid_f: float, interval_us: float) -> CommandResult:
        if not (math.isfinite(msgid_f) and math.isfinite(interval_us)):
            return CommandResult.DENIED
        msgid = int(msgid_f)
        if msgid not in self._default_intervals:
            return CommandResult.UNSUPPORTED
        if interval_us == 0:
            self._intervals.pop(msgid, None)
        elif interval_us == -1:
            self._intervals[msgid] = 0.0
        elif interval_us < 0 or interval_us > 60e6 or interval_us < 1000:
            return CommandResult.DENIED
        else:
            self._intervals[msgid] = interval_us * 1e-6
        self._next_due.pop(msgid, None)
        return CommandResult.ACCEPTED

    def _message_interval(self, msgid_f: float) -> CommandResult:
        """MAV_CMD_GET_MESSAGE_INTERVAL: answers MESSAGE_INTERVAL."""
        if not math.isfinite(msgid_f) or int(msgid_f) not in self._builders:
            return CommandResult.DENIED
        msgid = int(msgid_f)
        interval = self._intervals.get(msgid, self._default_intervals.get(msgid, 0.0))
        self.send(self.mav.message_interval_encode(msgid, int(interval * 1e6) if interval > 0 else -1))
        return CommandResult.ACCEPTED

    @property
    def _s(self) -> VehicleState:
        s = self.autopilot.state
        assert s is not None, "the SITL steps the autopilot before it serves MAVLink"
        return s

    def _boot_ms(self) -> int:
        return ((self.autopilot.time_us - self.autopilot.boot_us) // 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> mavlink.MAVLink_message:
        ap = self.autopilot
        main = ap.mode.value[0]
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if main in (MainMode.AUTO, MainMode.OFFBOARD):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_AUTO_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        status = (
            M.MAV_STATE_EMERGENCY
            if ap.terminated or ap.crashed
            else M.MAV_STATE_ACTIVE
            if ap.armed
            else M.MAV_STATE_STANDBY
        )
        return self.mav.heartbeat_encode(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, ap.mode.custom_mode, status, 3
        )

    def _sys_status(self) -> mavlink.MAVLink_message:
        ap, s = self.autopilot, self._s
        health = SENSORS | M.MAV_SYS_STATUS_GEOFENCE
        if ap.fence_breached:
            health &= ~M.MAV_SYS_STATUS_GEOFENCE
        if ap.prearm_ok:
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        if s.battery_charge < ap.params["BAT_LOW_THR"]:
            health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
        if ap.faults.gps_off:
            health &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        present = SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_GEOFENCE
        enabled = (
            present if ap.fence_enabled else present & ~M.MAV_SYS_STATUS_GEOFENCE
        )  # no fence: not enabled
        return self.mav.sys_status_encode(
            present,
            enabled,
            health,
            250,
            int(s.battery_voltage_v * 1000),
            int(s.battery_current_a * 100),
            int(round(s.battery_charge * 100)),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _extended_sys_state(self) -> mavlink.MAVLink_message:
        return self.mav.extended_sys_state_encode(
            M.MAV_VTOL_STATE_UNDEFINED, int(self.autopilot.landed_state)
        )

    def _attitude(self) -> mavlink.MAVLink_message:
        s = self._s
        return self.mav.attitude_encode(self._boot_ms(), *s.euler, *s.rates)

    def _attitude_quaternion(self) -> mavlink.MAVLink_message:
        s = self._s
        return self.mav.attitude_quaternion_encode(self._boot_ms(), *s.attitude, *s.rates, [0.0] * 4)

    def _local_position(self) -> mavlink.MAVLink_message:
        s = self._s
        return self.mav.local_position_ned_encode(self._boot_ms(), *s.position, *s.velocity)

    def _global_position(self) -> mavlink.MAVLink_message:
        s = self._s
        hdg = int(round(math.degrees(s.euler[2]) % 360.0 * 100)) % 36000
        return self.mav.global_position_int_encode(
            self._boot_ms(),
            int(round(s.lat_deg * 1e7)),
            int(round(s.lon_deg * 1e7)),
            int(round(s.alt_m * 1000)),
            int(round(-s.position[2] * 1000)),
            int(round(s.velocity[0] * 100)),
            int(round(s.velocity[1] * 100)),
            int(round(s.velocity[2] * 100)),
            hdg,
        )

    def _gps_raw(self) -> mavlink.MAVLink_message:
        s = self._s
        speed = math.hypot(s.velocity[0], s.velocity[1])
        cog = int(round(math.degrees(math.atan2(s.velocity[1], s.velocity[0])) % 360.0 * 100)) % 36000
        if self.autopilot.faults.gps_off:  # no fix: PX4's GPS_RAW_INT without one
            return self.mav.gps_raw_int_encode(
                self.autopilot.time_us, M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 0, 65535, 0
            )
        return self.mav.gps_raw_int_encode(
            self.autopilot.time_us,
            M.GPS_FIX_TYPE_3D_FIX,
            int(round(s.lat_deg * 1e7)),
            int(round(s.lon_deg * 1e7)),
            int(round(s.alt_m * 1000)),
            80,
            120,
            int(round(speed * 100)),
            cog if speed > 0.1 else 65535,
            14,
        )

    def _home_position(self) -> mavlink.MAVLink_message:
        lat, lon, alt = self.autopilot.home_global
        n, e, d = self.autopilot.home_ned
        return self.mav.home_position_encode(
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            n,
            e,
            d,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.autopilot.time_us,
        )

    def _battery_status(self) -> mavlink.MAVLink_message:
        s = self._s
        cells = min(self.battery_cells, 10)
        cell_mv = int(s.battery_voltage_v * 1000 / cells)
        voltages = [cell_mv] * cells + [65535] * (10 - cells)
        return self.mav.battery_status_encode(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            32767,
            voltages[:10],
            int(s.battery_current_a * 100),
            int(s.battery_consumed_mah),
            -1,
            int(round(s.battery_charge * 100)),
        )

    def _vfr_hud(self) -> mavlink.MAVLink_message:
        s = self._s
        speed = math.hypot(s.velocity[0], s.velocity[1])
        heading = int(round(math.degrees(s.euler[2]) % 360.0)) % 360
        return self.mav.vfr_hud_encode(
            speed,
            speed,
            heading,
            int(round(self.autopilot.controller.collective * 100)),
            s.alt_m,
            -s.velocity[2],
        )

    def _altitude(self) -> mavlink.MAVLink_message:
        s = self._s
        return self.mav.altitude_encode(
            self.autopilot.time_us,
            s.alt_m,
            s.alt_m,
            -s.position[2],
            -s.position[2],
            float("nan"),
            float("nan"),
        )

    def _mission_current(self) -> mavlink.MAVLink_message:
        ap = self.autopilot
        items = ap.missions[MissionType.MISSION]
        if not items:
            state = M.MISSION_STATE_NO_MISSION
        elif ap.mission_finished:
            state = M.MISSION_STATE_COMPLETE
        elif ap.mode is FlightMode.MISSION:
            state = M.MISSION_STATE_ACTIVE
        elif ap.mission_current > 0:
            state = M.MISSION_STATE_PAUSED
        else:
            state = M.MISSION_STATE_NOT_STARTED
        return self.mav.mission_current_encode(
            ap.mission_current, len(items), state, 1 if ap.mode is FlightMode.MISSION else 0
        )

    def _autopilot_version(self) -> mavlink.MAVLink_message:
        return self.mav.autopilot_version_encode(
            CAPABILITIES,
            PX4_VERSION,
            PX4_VERSION,
            0,
            0,
            custom_version_bytes(git_hash()),
            [0] * 8,
            [0] * 8,
            0x26AC,
            0x0011,
            0x5359_5452_4143_4B00 | self.sysid,
        )

    def _servo_output_raw(self) -> mavlink.MAVLink_message:
        """The four ESC outputs as PWM: 1000 us stopped, 2000 us full (a motor test shows here)."""
        pwm = [int(round(1000 + 1000 * min(max(e, 0.0), 1.0))) for e in self.autopilot.esc]
        return self.mav.servo_output_raw_encode(self.autopilot.time_us & 0xFFFFFFFF, 0, *pwm, *[0] * 4)

    def _flight_information(self) -> mavlink.MAVLink_message:
        """As PX4 fills it: arming and take-off times (us since boot, 0 when not armed or not yet flown),
        the flight number COM_FLIGHT_UUID."""
        ap = self.autopilot

        def since_boot(t_us: int) -> int:
            return max(t_us - ap.boot_us, 0) if t_us and ap.armed else 0

        return self.mav.flight_information_encode(
            self._boot_ms(),
            since_boot(ap.arm_time_us),
            since_boot(ap.takeoff_time_us),
            int(ap.params["COM_FLIGHT_UUID"]),
            0,
        )

    def _orbit_status(self) -> mavlink.MAVLink_message | None:
        ap, o = self.autopilot, self.autopilot.orbit_sp
        if o is None or ap.mode is not FlightMode.ORBIT:
            return None
        lat, lon, alt = ap.home.to_global(o.north, o.east, o.down)
        radius = o.radius if o.clockwise else -o.radius
        return self.mav.orbit_execution_status_encode(
            ap.time_us, radius, M.MAV_FRAME_GLOBAL_INT, int(round(lat * 1e7)), int(round(lon * 1e7)), alt
        )

    def _gimbal_attitude(self) -> mavlink.MAVLink_message:
        g = self.gimbal
        assert g is not None
        flags = M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
        if g.yaw_lock:
            flags |= M.GIMBAL_DEVICE_FLAGS_YAW_LOCK
        q = quat_from_euler(0.0, g.pitch, g.yaw)  # yaw relative to the vehicle (the device frame)
        nan = float("nan")
        return self.mav.gimbal_device_attitude_status_encode(
            0, 0, self._boot_ms(), flags, list(q), nan, nan, nan, 0, nan, nan, 1
        )

    def _gimbal_manager_status(self) -> mavlink.MAVLink_message:
        g = self.gimbal
        assert g is not None
        flags = M.GIMBAL_MANAGER_FLAGS_YAW_LOCK if g.yaw_lock else 0
        return self.mav.gimbal_manager_status_encode(self._boot_ms(), flags, 1, 0, 0, 0, 0)

    def _gimbal_manager_information(self) -> mavlink.MAVLink_message:
        caps = (
            M.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
            | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
            | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW
            | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
            | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_ROLL_LOCK
        )
        return self.mav.gimbal_manager_information_encode(
            self._boot_ms(), caps, 1, 0.0, 0.0, math.radians(-90), math.radians(30), -math.pi, math.pi
        )

    def _gimbal_device_information(self) -> mavlink.MAVLink_message:
        """The simulated two-axis gimbal, as the device attached to the autopilot (device id 1)."""
        caps = (
            M.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS
            | M.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
            | M.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW
            | M.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK
            | M.GIMBAL_DEVICE_CAP_FLAGS_HAS_ROLL_LOCK
        )
        return self.mav.gimbal_device_information_encode(
            self._boot_ms(),
            b"skytrack",
            b"sim gimbal 2-axis",
            b"",
            PX4_VERSION,
            0,
            0x5359_5452_4143_4B00 | self.sysid,
            caps,
            0,
            0.0,
            0.0,
            math.radians(-90),
            math.radians(30),
            -math.pi,
            math.pi,
            1,
        )
