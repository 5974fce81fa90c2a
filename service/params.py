"""Autopilot parameters with PX4's names, types, defaults and ranges.

Values persist in a JSON file so they survive a restart, as PX4's parameter
storage does. On the wire, integer parameters use PX4's byte-wise encoding:
the int32's four bytes travel in PARAM_VALUE's float field unconverted
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import json
import math
import os
import struct
import tempfile
import threading
import time
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values PX4 uses."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    type: ParamType
    default: float
    minimum: float
    maximum: float
    description: str


def _f(name: str, default: float, lo: float, hi: float, doc: str) -> ParamSpec:
    return ParamSpec(name, ParamType.REAL32, default, lo, hi, doc)


def _i(name: str, default: int, lo: int, hi: int, doc: str) -> ParamSpec:
    return ParamSpec(name, ParamType.INT32, default, lo, hi, doc)


# Defaults are PX4's except where noted; the controller gains are tuned for
# JSBSim's F450 (see tests/test_control_quality.py for the figures they reach).
PARAMS: tuple[ParamSpec, ...] = (
    _i("SYS_AUTOSTART", 4001, 0, 9999999, "Airframe (4001: generic quadcopter)."),
    _i("MAV_SYS_ID", 1, 1, 250, "MAVLink system id."),
    _i("MAV_COMP_ID", 1, 1, 250, "MAVLink component id."),
    _i("MAV_TYPE", 2, 0, 40, "MAV_TYPE reported in HEARTBEAT (2: quadrotor)."),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 500.0, "Takeoff altitude above home, m."),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0, "Default waypoint acceptance radius, m."),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "Waypoint altitude acceptance, m."),
    _f("RTL_RETURN_ALT", 30.0, 0.0, 1000.0, "Return altitude above home, m (PX4: 60)."),
    _f("RTL_DESCEND_ALT", 10.0, 2.0, 1000.0, "Altitude above home to descend to before landing, m."),
    _f("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "Hover time above home before landing, s."),
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "Offboard setpoint timeout before failsafe, s."),
    _f("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "Manual control (RC, joystick) lost after this long without it, s."),
    _i("COM_POS_FS_DELAY", 1, 1, 100, "Global position lost this long (s) before the position failsafe."),
    _i(
        "CBRK_FLIGHTTERM",
        121212,
        0,
        121212,
        "Circuit breaker for flight termination: 121212 (PX4's default) disables it; 0 enables it.",
    ),
    _i(
        "SYS_FAILURE_EN",
        0,
        0,
        1,
        "Failure injection: 1 lets MAV_CMD_INJECT_FAILURE stop motors and empty the battery (PX4's "
        "default 0).",
    ),
    _i(
        "COM_OBL_RC_ACT",
        5,
        0,
        7,
        "Offboard-loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, "
        "6 Terminate, 7 Disarm (PX4: 0; Hold here, since no RC is attached).",
    ),
    _i(
        "COM_MOT_TEST_EN", 1, 0, 1, "Motor test: 1 lets DO_MOTOR_TEST / ACTUATOR_TEST spin a motor, disarmed."
    ),
    _i("COM_FLIGHT_UUID", 0, 0, 2147483647, "Flight number: counts up at every arming (FLIGHT_INFORMATION)."),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "Auto-disarm this long after landing, s (<0: never)."),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "Auto-disarm if not taken off this long after arming, s."),
    _i(
        "COM_LOW_BAT_ACT",
        3,
        0,
        3,
        "Battery failsafe: 0 Warning, 2 Land, 3 Return at critical and land at emergency.",
    ),
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "Low battery threshold (warning, no arming), 0..1."),
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "Critical battery threshold (failsafe action), 0..1."),
    _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "Emergency battery threshold (land now), 0..1."),
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "Geofence: horizontal distance from home, m (0: off)."),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "Geofence: height above home, m (0: off)."),
    _i("GF_ACTION", 2, 0, 5, "Geofence action: 0 None, 1 Warning, 2 Hold, 3 Return, 4 Terminate, 5 Land."),
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "Horizontal speed limit, m/s."),
    _f("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "Horizontal cruise speed in auto modes, m/s."),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "Ascent speed limit, m/s."),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "Descent speed limit, m/s."),
    _f("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "Takeoff climb rate, m/s."),
    _f("MPC_LAND_SPEED", 0.7, 0.6, 4.0, "Landing descent rate, m/s."),
    _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "Below this height above home, slow the descent, m."),
    _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "Maximum tilt in flight, deg."),
    _f("MPC_THR_HOVER", 0.172, 0.1, 0.8, "Normalised hover thrust (F450 in JSBSim: 0.172)."),
    _f("MPC_THR_MIN", 0.05, 0.05, 0.5, "Minimum collective thrust in flight."),
    _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "Maximum collective thrust."),
    _f("MPC_XY_P", 0.95, 0.0, 2.0, "Horizontal position gain, 1/s."),
    _f("MPC_Z_P", 1.0, 0.0, 1.5, "Vertical position gain, 1/s."),
    _f("MPC_XY_VEL_P_ACC", 3.0, 1.2, 5.0, "Horizontal velocity P gain, (m/s^2)/(m/s)."),
    _f("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "Horizontal velocity I gain."),
    _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "Horizontal velocity D gain."),
    _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "Vertical velocity P gain."),
    _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "Vertical velocity I gain."),
    _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "Vertical velocity D gain."),
    _f("MPC_YAWRAUTO_MAX", 45.0, 5.0, 360.0, "Yaw rate limit in auto modes, deg/s."),
    _f("MC_ROLL_P", 6.5, 0.0, 12.0, "Roll attitude gain, 1/s."),
    _f("MC_PITCH_P", 6.5, 0.0, 12.0, "Pitch attitude gain, 1/s."),
    _f("MC_YAW_P", 2.8, 0.0, 5.0, "Yaw attitude gain, 1/s."),
    _f("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "Yaw priority against roll and pitch."),
    _f("MC_ROLLRATE_P", 0.06, 0.01, 0.5, "Roll rate P gain."),
    _f("MC_ROLLRATE_I", 0.1, 0.0, 1.0, "Roll rate I gain."),
    _f("MC_ROLLRATE_D", 0.002, 0.0, 0.01, "Roll rate D gain."),
    _f("MC_PITCHRATE_P", 0.06, 0.01, 0.6, "Pitch rate P gain."),
    _f("MC_PITCHRATE_I", 0.1, 0.0, 1.0, "Pitch rate I gain."),
    _f("MC_PITCHRATE_D", 0.002, 0.0, 0.01, "Pitch rate D gain."),
    _f("MC_YAWRATE_P", 0.3, 0.0, 0.6, "Yaw rate P gain."),
    _f("MC_YAWRATE_I", 0.1, 0.0, 0.6, "Yaw rate I gain."),
    _f("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "Roll rate limit, deg/s."),
    _f("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "Pitch rate limit, deg/s."),
    _f("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "Yaw rate limit, deg/s."),
    _f("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "Yaw rate at full stick in manual modes, deg/s."),
    _f("FLW_TGT_HT", 8.0, 8.0, 1000.0, "Follow Me: height above home, m."),
    _f("FLW_TGT_DST", 8.0, 1.0, 1000.0, "Follow Me: horizontal distance to the target, m."),
    _f("FLW_TGT_FA", 180.0, -180.0, 180.0, "Follow Me: angle from the target's course, deg (180: behind)."),
    _f("FLW_TGT_RS", 0.1, 0.0, 1.0, "Follow Me: smoothing of the target's position (0: none, 1: most)."),
    _i("FLW_TGT_ALT_M", 0, 0, 2, "Follow Me altitude: 0 above home, 1 above terrain, 2 the target's."),
    _f("FLW_TGT_MAX_VEL", 5.0, 0.0, 20.0, "Follow Me: speed limit moving around the target, m/s."),
    _f("MPC_MAN_TILT_MAX", 35.0, 1.0, 85.0, "Tilt at full stick in Manual, Stabilized and Altitude, deg."),
    _f("MC_ACRO_R_MAX", 100.0, 0.0, 1800.0, "Roll rate at full stick in Acro, deg/s."),
    _f("MC_ACRO_P_MAX", 100.0, 0.0, 1800.0, "Pitch rate at full stick in Acro, deg/s."),
    _f("MC_ACRO_Y_MAX", 100.0, 0.0, 1800.0, "Yaw rate at full stick in Acro, deg/s."),
)

SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMS}


class ParamError(ValueError):
    """A parameter write that was refused; the message says why."""


def encode_bytewise(value: float, ptype: ParamType) -> float:
    """The float that carries `value` in PARAM_VALUE/PARAM_SET under PX4's encoding."""
    if ptype is ParamType.INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_bytewise(wire: float, ptype: ParamType) -> float:
    if ptype is ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


SAVE_COALESCE_S = 0.25  # parameter sets within this time are written to disk once


class ParamStore:
    """The autopilot's parameters, saved to `path` (if given) after every change.

    Saving happens off the control loop: a writer thread coalesces the sets of SAVE_COALESCE_S into one
    write, fsyncs the file and its folder, and keeps the file it replaces as PATH.bak. A saved file that
    cannot be read, or that holds invalid entries, stops the start with one line naming the file, the
    entries and the reason; with `reset=True` (`skytrack sitl --reset-params`) the backup is used instead,
    or the defaults when the backup is broken too (`self.recovered` says which)."""

    def __init__(self, path: Path | None = None, reset: bool = False) -> None:
        self.path = path
        self._values: dict[str, float] = {p.name: float(p.default) for p in PARAMS}
        self.names: tuple[str, ...] = tuple(p.name for p in PARAMS)
        self.recovered: str | None = None  # "backup" or "defaults" when a broken file was set aside
        self.unknown: list[str] = []  # saved names this version does not have (kept out, reported)
        self._lock = threading.Lock()
        self._dirty = threading.Event()
        self._closed = False
        self._writer: threading.Thread | None = None
        if path is not None and path.exists():
            try:
                self._values.update(self._read(path))
            except ParamError:
                if not reset:
                    raise
                self.recovered = "defaults"
                backup = self.backup_path
                if backup.exists():
                    try:
                        self._values.update(self._read(backup))
                        self.recovered = "backup"
                    except ParamError:
                        pass
                self._dirty.set()  # the recovered values replace the broken file
        if path is not None:
            self._writer = threading.Thread(target=self._write_loop, name="params-writer", daemon=True)
            self._writer.start()

    @property
    def backup_path(self) -> Path:
        assert self.path is not None
        return self.path.with_name(self.path.name + ".bak")

    def _read(self, path: Path) -> dict[str, float]:
        hint = "fix it, or start with --reset-params (the backup, else the defaults)"
        try:
            text = path.read_text()
        except OSError as exc:
            raise ParamError(f"{path}: cannot read saved parameters ({exc.strerror}); {hint}") from None
        try:
            saved = json.loads(text)
        except json.JSONDecodeError as exc:
            what = "empty" if not text.strip() else f"not valid JSON (line {exc.lineno}: {exc.msg})"
            raise ParamError(f"{path}: {what}; {hint}") from None
        if not isinstance(saved, dict):
            raise ParamError(f"{path}: expected a JSON object of NAME: value; {hint}")
        values, bad = {}, []
        for name, value in saved.items():
            spec = SPECS.get(name)
            if spec is None:
                self.unknown.append(name)
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                bad.append(f"{name}={value!r} (not a number)")
                continue
            try:
                values[name] = self._validated(spec, float(value))
            except ParamError as exc:
                bad.append(str(exc))
        if bad:
            raise ParamError(f"{path}: invalid entries: {'; '.join(bad)}; {hint}")
        return values

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def spec(self, name: str) -> ParamSpec:
        try:
            return SPECS[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    @staticmethod
    def _validated(spec: ParamSpec, value: float) -> float:
        if not math.isfinite(value):
            raise ParamError(f"{spec.name}: {value} is not a finite number")
        if spec.type is ParamType.INT32 and value != int(value):
            raise ParamError(f"{spec.name}: {value} is not an integer")
        if not spec.minimum <= value <= spec.maximum:
            raise ParamError(f"{spec.name}: {value:g} is outside {spec.minimum:g}..{spec.maximum:g}")
        return value

    def set(self, name: str, value: float) -> float:
        """Set a parameter (in its natural units); raise ParamError if refused. Saved shortly after."""
        spec = self.spec(name)
        with self._lock:
            self._values[name] = self._validated(spec, float(value))
        self._dirty.set()
        return self._values[name]

    def reset_all(self) -> None:
        with self._lock:
            self._values = {p.name: float(p.default) for p in PARAMS}
        self._dirty.set()

    def _write_loop(self) -> None:
        while not self._closed:
            self._dirty.wait()
            if self._closed:
                break
            time.sleep(SAVE_COALESCE_S)  # the sets that follow within this time are written together
            self._dirty.clear()
            self._save()

    def close(self) -> None:
        """Write what is pending and stop the writer (the SITL calls it on its way out)."""
        if self._writer is None or self._closed:
            return
        self._closed = True
        self._dirty.set()
        self._writer.join(timeout=5)
        self._save()

    def _save(self) -> None:
        if self.path is None:
            return
        with self._lock:
            changed = {n: v for n, v in self._values.items() if v != SPECS[n].default}
        text = json.dumps(changed, indent=1, sort_keys=True)
        folder = self.path.parent
        folder.mkdir(parents=True, exist_ok=True)
        try:
            if self.path.exists() and self.path.read_text() == text:
                return  # nothing new to write
        except OSError:
            pass
        # write, fsync, keep the old file as .bak (a hard link: the path never goes missing), then rename
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".params-")
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if self.path.exists():
            link = folder / f".params-bak-{os.getpid()}"
            try:
                link.unlink(missing_ok=True)
                os.link(self.path, link)
                os.replace(link, self.backup_path)
            except OSError:
                pass  # a filesystem without hard links: no backup, the save itself still safe
        os.replace(tmp, self.path)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
