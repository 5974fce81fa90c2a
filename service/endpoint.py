"""The autopilot's MAVLink 2 endpoint: PX4's mavlink module, in one place.

It owns the links, decodes what clients send into typed `Autopilot` calls,
streams telemetry at per-message rates (SET_MESSAGE_INTERVAL changes them),
runs the parameter and mission micro-services, forwards messages meant for
other components (the companion computer's camera-tracking commands), and
records every packet in both directions to a `.tlog`.

Bad input never escapes this module: a packet that fails to parse, has a bad
CRC or an unknown id is counted and dropped; a command with bad parameters is
answered with the MAVLink refusal (DENIED, UNSUPPORTED, ...).
"""

from __future__ import annotations

import logging
import math
import selectors
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from skytrack.service.autopilot import (
    FORCE_MAGIC,
    Autopilot,
    CommandResult,
    OffboardFrame,
    OffboardSetpoint,
    OffboardSetpointError,
    Severity,
)
from skytrack.service.config import MavlinkConfig, TelemetryConfig
from skytrack.service.links import Peer, TcpServer, UdpLink
from skytrack.service.mission import MAX_ITEMS, MissionItem, MissionResult, MissionType, validate_item
from skytrack.service.modes import FlightMode, MainMode
from skytrack.service.params import ParamError, ParamType, decode_bytewise, encode_bytewise
from skytrack.sim.camera import Gimbal
from skytrack.sim.geometry import quat_from_euler
from skytrack.sim.vehicle import VehicleState

log = logging.getLogger("skytrack.mavlink")
M = mavlink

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
# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (POSITION_TARGET_TYPEMASK)
IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11
PARAM_BURST = 25  # PARAM_VALUEs per service call while streaming the list
MISSION_RETRY_S = 0.25
MISSION_RETRIES = 8


class _Broadcast:
    """File-like sink pymavlink writes packed messages into: fans out to links and the tlog."""

    def __init__(self, endpoint: "MavlinkEndpoint") -> None:
        self.endpoint = endpoint

    def write(self, buf: bytes) -> None:
        self.endpoint._send_raw(bytes(buf))


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem]
    last_tx: float
    retries: int = 0


class TlogWriter:
    """MAVProxy's .tlog: each packet prefixed by its big-endian uint64 time in microseconds."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f = open(path, "ab")
        self._last_flush = time.monotonic()

    def write(self, buf: bytes) -> None:
        self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self._f.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


class MavlinkEndpoint:
    """All of the autopilot's MAVLink: links, streams, micro-services, routing, logging."""

    def __init__(
        self,
        autopilot: Autopilot,
        config: MavlinkConfig,
        telemetry: TelemetryConfig,
        tlog_path: Path | None = None,
        battery_cells: int = 3,
        gimbal: Gimbal | None = None,
    ) -> None:
        self.autopilot = autopilot
        self.gimbal = gimbal
        self.battery_cells = battery_cells
        self.config = config
        self.sysid = config.system_id
        self.compid = 1
        self.mav = M.MAVLink(_Broadcast(self), srcSystem=self.sysid, srcComponent=self.compid)
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        self.links: list[UdpLink | TcpServer] = []
        self.selector = selectors.DefaultSelector()
        host = config.target_host
        self.links.append(UdpLink("gcs", (config.bind_host, config.gcs_local_port), (host, config.gcs_port)))
        self.links.append(UdpLink("api", (config.bind_host, config.api_local_port), (host, config.api_port)))
        self.links.append(UdpLink("onboard", (config.bind_host, config.onboard_local_port), (host, config.onboard_port)))
        for link in self.links:
            self.selector.register(link.sock, selectors.EVENT_READ, link)
        self.tcp: TcpServer | None = None
        if config.tcp_port:
            self.tcp = TcpServer("tcp", (config.bind_host, config.tcp_port), on_drop=self._forget_connection)
            self.links.append(self.tcp)
            self.selector.register(self.tcp.sock, selectors.EVENT_READ, "accept")

        self._intervals: dict[int, float] = {}
        self._default_intervals = {
            M.MAVLINK_MSG_ID_HEARTBEAT: _interval(telemetry.heartbeat_hz),
            M.MAVLINK_MSG_ID_SYS_STATUS: _interval(telemetry.sys_status_hz),
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _interval(telemetry.extended_sys_state_hz),
            M.MAVLINK_MSG_ID_ATTITUDE: _interval(telemetry.attitude_hz),
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _interval(telemetry.attitude_quaternion_hz),
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _interval(telemetry.local_position_hz),
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _interval(telemetry.global_position_hz),
            M.MAVLINK_MSG_ID_GPS_RAW_INT: _interval(telemetry.gps_raw_hz),
            M.MAVLINK_MSG_ID_HOME_POSITION: _interval(telemetry.home_position_hz),
            M.MAVLINK_MSG_ID_BATTERY_STATUS: _interval(telemetry.battery_status_hz),
            M.MAVLINK_MSG_ID_VFR_HUD: _interval(telemetry.vfr_hud_hz),
            M.MAVLINK_MSG_ID_ALTITUDE: _interval(telemetry.altitude_hz),
            M.MAVLINK_MSG_ID_MISSION_CURRENT: _interval(telemetry.mission_current_hz),
        }
        if gimbal is not None:
            self._default_intervals[M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS] = _interval(telemetry.gimbal_hz)
            self._default_intervals[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS] = _interval(1.0)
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
        }
        if gimbal is not None:
            self._builders[M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS] = self._gimbal_attitude
            self._builders[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS] = self._gimbal_manager_status
            self._builders[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION] = self._gimbal_manager_information
        self._next_due: dict[int, int] = {}
        self._param_queue: list[int] = []
        self._upload: _Upload | None = None
        self._last_mission_current: tuple[int, bool] | None = None
        self.stats = {"received": 0, "bad": 0, "forwarded": 0, "sent": 0}

    # ------------------------------------------------------------------ plumbing

    def _send_raw(self, buf: bytes, exclude: Peer | None = None) -> None:
        self.stats["sent"] += 1
        for link in self.links:
            link.send(buf, exclude)
        if self.tlog:
            self.tlog.write(buf)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.mav.send(msg)

    def close(self) -> None:
        if self.tlog:
            self.tlog.close()
        for link in self.links:
            link.close()
        self.selector.close()

    def _forget_connection(self, conn) -> None:
        """A TCP client went away (closed, reset, or dropped on a send error): its fd may be reused next."""
        try:
            self.selector.unregister(conn)
        except (KeyError, ValueError, OSError):
            pass

    def poll(self, timeout: float = 0.0) -> int:
        """Read whatever clients sent (waiting up to `timeout` s); returns packets handled."""
        handled = 0
        for key, _ in self.selector.select(timeout):
            data = key.data
            if data == "accept":
                assert self.tcp is not None
                for conn in self.tcp.accept():
                    self.selector.register(conn, selectors.EVENT_READ, ("tcp", conn))
                continue
            if isinstance(data, tuple):
                assert self.tcp is not None
                conn = data[1]
                chunks = self.tcp.receive(conn)
            else:
                chunks = data.receive()
            for peer, raw in chunks:
                handled += self._ingest(peer, raw)
        return handled

    def _ingest(self, peer: Peer, raw: bytes) -> int:
        try:
            msgs = peer.parser.parse_buffer(raw) or []
        except Exception as exc:  # pymavlink raises on some malformed input even when robust
            self.stats["bad"] += 1
            log.debug("dropping malformed data from %s: %s", peer.name, exc)
            peer.parser = type(peer.parser)(None)
            peer.parser.robust_parsing = True
            return 0
        n = 0
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats["bad"] += 1
                continue
            self.stats["received"] += 1
            if self.tlog:
                self.tlog.write(msg.get_msgbuf())
            try:
                self._route(peer, msg)
            except Exception:  # a handler bug must never take the vehicle down
                log.exception("error handling %s from %s", msg.get_type(), peer.name)
            n += 1
        return n

    def _route(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            return  # our own packet echoed back: never act on it
        target_sys = getattr(msg, "target_system", 0)
        target_comp = getattr(msg, "target_component", 0)
        if not (target_sys == self.sysid and target_comp == self.compid):
            # Forward to every other client, as PX4 does with MAV_x_FORWARD: a ground
            # station's camera-tracking command reaches the companion computer.
            self.stats["forwarded"] += 1
            self._send_raw(msg.get_msgbuf(), exclude=peer)
        if target_sys in (0, self.sysid) and target_comp in (0, self.compid):
            handler = getattr(self, "_on_" + msg.get_type().lower(), None)
            if handler is not None:
                handler(msg)

    # ------------------------------------------------------------------ periodic work

    def service(self, now_us: int) -> None:
        """Send what is due at sim time `now_us`: streams, statustexts, protocol retries."""
        ap = self.autopilot
        while ap.statustexts:
            severity, text = ap.statustexts.popleft()
            self.send(self.mav.statustext_encode(severity, text.encode()[:50]))
        while ap.reached:
            self.send(self.mav.mission_item_reached_encode(ap.reached.popleft()))
        mc = (ap.mission_current, ap.mode is FlightMode.MISSION)
        if mc != self._last_mission_current:
            self._last_mission_current = mc
            self.send(self._mission_current())
        for msgid, default in self._default_intervals.items():
            interval = self._intervals.get(msgid, default)
            if interval <= 0:
                continue
            due = self._next_due.get(msgid, 0)
            if now_us >= due:
                self._next_due[msgid] = max(due + int(interval * 1e6), now_us) if due else now_us + int(interval * 1e6)
                self.send(self._builders[msgid]())
        for _ in range(min(PARAM_BURST, len(self._param_queue))):
            self._send_param(self._param_queue.pop(0))
        up = self._upload
        if up is not None and time.monotonic() - up.last_tx > MISSION_RETRY_S:
            if up.retries >= MISSION_RETRIES:
                log.warning("mission upload from %s timed out", up.partner)
                self._upload = None
            else:
                up.retries += 1
                self._request_item(up)
        if self.tcp:
            for conn in list(self.tcp.peers):
                self.tcp.flush(conn)

    # ------------------------------------------------------------------ telemetry builders

    @property
    def _s(self) -> VehicleState:
        s = self.autopilot.state
        assert s is not None, "the SITL steps the autopilot before it serves MAVLink"
        return s

    def _boot_ms(self) -> int:
        return (self.autopilot.time_us // 1000) & 0xFFFFFFFF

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
        status = M.MAV_STATE_EMERGENCY if ap.terminated else M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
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
        present = SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_GEOFENCE
        return self.mav.sys_status_encode(
            present,
            present,
            health,
            250,
            int(s.battery_voltage_v * 1000),
            int(s.battery_current_a * 100),
            int(round(s.battery_charge * 100)),
            0, 0, 0, 0, 0, 0,
        )

    def _extended_sys_state(self) -> mavlink.MAVLink_message:
        return self.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, int(self.autopilot.landed_state))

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
        return self.mav.gps_raw_int_encode(
            self.autopilot.time_us,
            M.GPS_FIX_TYPE_3D_FIX,
            int(round(s.lat_deg * 1e7)),
            int(round(s.lon_deg * 1e7)),
            int(round(s.alt_m * 1000)),
            80, 120,
            int(round(speed * 100)),
            cog if speed > 0.1 else 65535,
            14,
        )

    def _home_position(self) -> mavlink.MAVLink_message:
        h = self.autopilot.home
        return self.mav.home_position_encode(
            int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)), int(round(h.alt_m * 1000)),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.autopilot.time_us,
        )

    def _battery_status(self) -> mavlink.MAVLink_message:
        s = self._s
        cells = min(self.battery_cells, 10)
        cell_mv = int(s.battery_voltage_v * 1000 / cells)
        voltages = [cell_mv] * cells + [65535] * (10 - cells)
        return self.mav.battery_status_encode(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, voltages[:10],
            int(s.battery_current_a * 100), int(s.battery_consumed_mah), -1,
            int(round(s.battery_charge * 100)),
        )

    def _vfr_hud(self) -> mavlink.MAVLink_message:
        s = self._s
        speed = math.hypot(s.velocity[0], s.velocity[1])
        heading = int(round(math.degrees(s.euler[2]) % 360.0)) % 360
        return self.mav.vfr_hud_encode(
            speed, speed, heading, int(round(self.autopilot.controller.collective * 100)), s.alt_m, -s.velocity[2]
        )

    def _altitude(self) -> mavlink.MAVLink_message:
        s = self._s
        return self.mav.altitude_encode(
            self.autopilot.time_us, s.alt_m, s.alt_m, -s.position[2], -s.position[2], float("nan"), float("nan")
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
            CAPABILITIES, PX4_VERSION, PX4_VERSION, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011,
            0x5359_5452_4143_4B00 | self.sysid,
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
            M.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
            | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
            | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_ROLL_LOCK
        )
        return self.mav.gimbal_manager_information_encode(
            self._boot_ms(), caps, 1, 0.0, 0.0, math.radians(-90), math.radians(30), -math.pi, math.pi
        )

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

    # ------------------------------------------------------------------ commands

    def _ack(self, msg: mavlink.MAVLink_message, result: int) -> None:
        self.send(self.mav.command_ack_encode(
            msg.command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        ))

    def _on_command_long(self, msg: mavlink.MAVLink_message) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._ack(msg, self._command(msg.command, params))

    def _on_command_int(self, msg: mavlink.MAVLink_message) -> None:
        nan = float("nan")
        lat, lon = (nan, nan) if msg.x == 0 and msg.y == 0 else (msg.x * 1e-7, msg.y * 1e-7)
        alt = msg.z
        if msg.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt = msg.z + self.autopilot.home.alt_m
        elif msg.frame not in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT) and msg.command == M.MAV_CMD_DO_REPOSITION:
            self._ack(msg, CommandResult.UNSUPPORTED)
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, alt)
        self._ack(msg, self._command(msg.command, params))

    def _command(self, command: int, p: tuple[float, ...]) -> CommandResult:
        ap = self.autopilot
        c = M
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return CommandResult.DENIED
            force = int(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False
            return ap.arm(force) if p[0] == 1.0 else ap.disarm(force)
        if command == c.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(v) for v in p[:3]) or not (int(p[0]) & c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return CommandResult.DENIED
            mode = FlightMode.from_px4(int(p[1]), int(p[2]))
            if mode is None:
                ap.say(Severity.CRITICAL, f"Unsupported mode {int(p[1])}/{int(p[2])}")
                return CommandResult.UNSUPPORTED
            return ap.set_mode(mode)
        if command == c.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(p[6])
        if command == c.MAV_CMD_NAV_LAND:
            return ap.land()
        if command == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.return_to_launch()
        if command == c.MAV_CMD_NAV_LOITER_UNLIM:
            return ap.set_mode(FlightMode.HOLD)
        if command == c.MAV_CMD_DO_REPOSITION:
            return ap.reposition(p[4], p[5], p[6])
        if command == c.MAV_CMD_MISSION_START:
            first = int(p[0]) if math.isfinite(p[0]) else 0
            if first > 0 and ap.set_mission_current(first) is not CommandResult.ACCEPTED:
                return CommandResult.DENIED
            return ap.set_mode(FlightMode.MISSION)
        if command == c.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p[0]):
                return CommandResult.DENIED
            return ap.set_mission_current(int(p[0]))
        if command == c.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and 0 < p[1] <= ap.params["MPC_XY_VEL_MAX"]):
                return CommandResult.DENIED
            ap.params.set("MPC_XY_CRUISE", max(3.0, p[1]))
            ap.params_changed()
            return CommandResult.ACCEPTED
        if command == c.MAV_CMD_DO_FLIGHTTERMINATION:
            if not math.isfinite(p[0]):
                return CommandResult.DENIED
            return ap.terminate() if p[0] > 0.5 else CommandResult.ACCEPTED
        if command == c.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            flags = int(p[4]) if math.isfinite(p[4]) else 0
            return self._point_gimbal(math.radians(p[0]), math.radians(p[1]), bool(flags & c.GIMBAL_MANAGER_FLAGS_YAW_LOCK))
        if command == c.MAV_CMD_DO_MOUNT_CONTROL:
            return self._point_gimbal(math.radians(p[0]), math.radians(p[2]), False)
        if command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1])
        if command == c.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]) or int(p[0]) not in self._builders:
                return CommandResult.DENIED
            msgid = int(p[0])
            interval = self._intervals.get(msgid, self._default_intervals.get(msgid, 0.0))
            self.send(self.mav.message_interval_encode(msgid, int(interval * 1e6) if interval > 0 else -1))
            return CommandResult.ACCEPTED
        if command == c.MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]):
                return CommandResult.DENIED
            builder = self._builders.get(int(p[0]))
            if builder is None:
                return CommandResult.UNSUPPORTED
            self.send(builder())
            return CommandResult.ACCEPTED
        if command == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send(self._autopilot_version())
            return CommandResult.ACCEPTED
        if command == c.MAV_CMD_GET_HOME_POSITION:
            self.send(self._home_position())
            return CommandResult.ACCEPTED
        if command == c.MAV_CMD_PREFLIGHT_STORAGE:
            if p[0] == 2.0 and not ap.armed:  # reset parameters to defaults
                ap.params.reset_all()
                ap.params_changed()
                return CommandResult.ACCEPTED
            return CommandResult.DENIED if ap.armed else CommandResult.UNSUPPORTED
        return CommandResult.UNSUPPORTED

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

    def _on_timesync(self, msg: mavlink.MAVLink_message) -> None:
        if msg.tc1 == 0:
            self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))

    # ------------------------------------------------------------------ parameters

    def _send_param(self, index: int) -> None:
        params = self.autopilot.params
        name = params.names[index]
        spec = params.spec(name)
        self.send(self.mav.param_value_encode(
            name.encode(), encode_bytewise(params[name], spec.type), int(spec.type), len(params.names), index
        ))

    def _on_param_request_list(self, msg: mavlink.MAVLink_message) -> None:
        self._param_queue = list(range(len(self.autopilot.params.names)))

    def _on_param_request_read(self, msg: mavlink.MAVLink_message) -> None:
        names = self.autopilot.params.names
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(msg.param_index)
            return
        name = _param_name(msg.param_id)
        if name in names:
            self._send_param(names.index(name))
        else:
            self.autopilot.say(Severity.ERROR, f"[pm] unknown param: {name}")

    def _on_param_set(self, msg: mavlink.MAVLink_message) -> None:
        params = self.autopilot.params
        name = _param_name(msg.param_id)
        if name not in params.names:
            self.autopilot.say(Severity.ERROR, f"[pm] unknown param: {name}")
            return
        spec = params.spec(name)
        index = params.names.index(name)
        if msg.param_type != spec.type:
            self.autopilot.say(Severity.ERROR, f"[pm] {name}: type {msg.param_type}, expected {int(spec.type)}")
            self._send_param(index)  # the unchanged value tells the client it was refused
            return
        try:
            params.set(name, decode_bytewise(msg.param_value, ParamType(spec.type)))
        except ParamError as exc:
            self.autopilot.say(Severity.ERROR, f"[pm] {exc}")
        else:
            self.autopilot.params_changed()
        self._send_param(index)

    # ------------------------------------------------------------------ missions

    def _partner(self, msg: mavlink.MAVLink_message) -> tuple[int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent())

    def _mission_ack(self, partner: tuple[int, int], result: MissionResult, mission_type: int) -> None:
        self.send(self.mav.mission_ack_encode(partner[0], partner[1], int(result), mission_type))

    def _on_mission_count(self, msg: mavlink.MAVLink_message) -> None:
        partner = self._partner(msg)
        mtype = msg.mission_type
        if mtype not in iter(MissionType):
            self._mission_ack(partner, MissionResult.UNSUPPORTED, mtype)
            return
        if msg.count > MAX_ITEMS:
            self._mission_ack(partner, MissionResult.NO_SPACE, mtype)
            return
        if msg.count == 0:
            self.autopilot.set_mission(mtype, [])
            self._mission_ack(partner, MissionResult.ACCEPTED, mtype)
            return
        self._upload = _Upload(partner, mtype, msg.count, [], time.monotonic())
        self._request_item(self._upload)

    def _request_item(self, up: _Upload) -> None:
        up.last_tx = time.monotonic()
        self.send(self.mav.mission_request_int_encode(up.partner[0], up.partner[1], len(up.items), up.mission_type))

    def _on_mission_item_int(self, msg: mavlink.MAVLink_message) -> None:
        self._receive_item(msg, msg.x, msg.y)

    def _on_mission_item(self, msg: mavlink.MAVLink_message) -> None:
        if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
            self._receive_item(msg, 2**31, 2**31)
        else:
            self._receive_item(msg, int(round(msg.x * 1e7)), int(round(msg.y * 1e7)))

    def _receive_item(self, msg: mavlink.MAVLink_message, x: int, y: int) -> None:
        up = self._upload
        partner = self._partner(msg)
        if up is None or up.partner != partner or msg.mission_type != up.mission_type:
            self._mission_ack(partner, MissionResult.DENIED if up else MissionResult.ERROR, msg.mission_type)
            return
        if msg.seq != len(up.items):
            if msg.seq > len(up.items):
                self._request_item(up)  # ask again for the one we need
            return
        item = MissionItem(
            msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
            msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z, msg.mission_type,
        )
        result = validate_item(item)
        if result is not MissionResult.ACCEPTED:
            self._upload = None
            self.autopilot.say(Severity.CRITICAL, f"Mission item {msg.seq} rejected: {result.name}")
            self._mission_ack(partner, result, up.mission_type)
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) == up.count:
            self._upload = None
            self.autopilot.set_mission(up.mission_type, up.items)
            self._mission_ack(partner, MissionResult.ACCEPTED, up.mission_type)
        else:
            self._request_item(up)

    def _on_mission_request_list(self, msg: mavlink.MAVLink_message) -> None:
        partner = self._partner(msg)
        items = self.autopilot.missions.get(msg.mission_type)
        if items is None:
            self._mission_ack(partner, MissionResult.UNSUPPORTED, msg.mission_type)
            return
        self.send(self.mav.mission_count_encode(partner[0], partner[1], len(items), msg.mission_type))

    def _send_item(self, msg: mavlink.MAVLink_message, as_int: bool) -> None:
        partner = self._partner(msg)
        items = self.autopilot.missions.get(msg.mission_type)
        if items is None or not 0 <= msg.seq < len(items):
            self._mission_ack(partner, MissionResult.INVALID_SEQUENCE, msg.mission_type)
            return
        it = items[msg.seq]
        current = 1 if msg.seq == self.autopilot.mission_current and msg.mission_type == MissionType.MISSION else 0
        if as_int:
            out = self.mav.mission_item_int_encode(
                partner[0], partner[1], it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type,
            )
        else:
            out = self.mav.mission_item_encode(
                partner[0], partner[1], it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x * 1e-7, it.y * 1e-7, it.z, it.mission_type,
            )
        self.send(out)

    def _on_mission_request_int(self, msg: mavlink.MAVLink_message) -> None:
        self._send_item(msg, as_int=True)

    def _on_mission_request(self, msg: mavlink.MAVLink_message) -> None:
        self._send_item(msg, as_int=False)

    def _on_mission_clear_all(self, msg: mavlink.MAVLink_message) -> None:
        mtype = msg.mission_type
        partner = self._partner(msg)
        if mtype == M.MAV_MISSION_TYPE_ALL:
            for t in MissionType:
                self.autopilot.set_mission(t, [])
        elif mtype in iter(MissionType):
            self.autopilot.set_mission(mtype, [])
        else:
            self._mission_ack(partner, MissionResult.UNSUPPORTED, mtype)
            return
        self._mission_ack(partner, MissionResult.ACCEPTED, mtype)

    def _on_mission_set_current(self, msg: mavlink.MAVLink_message) -> None:
        if self.autopilot.set_mission_current(msg.seq) is CommandResult.ACCEPTED:
            self.send(self._mission_current())


def _interval(rate_hz: float) -> float:
    return 1.0 / rate_hz if rate_hz > 0 else 0.0


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()
