"""What the autopilot says it is, as PX4 says it: its version and git hash (AUTOPILOT_VERSION), the
MAVLink versions it speaks (PROTOCOL_VERSION), its flight modes (AVAILABLE_MODES, CURRENT_MODE) and its
gimbal (GIMBAL_DEVICE_INFORMATION). Ground stations ask for these when they connect (QGroundControl,
MAVSDK's info and gimbal plugins).

PROTOCOL_VERSION (id 300) is in no pymavlink dialect; AVAILABLE_MODES and CURRENT_MODE are in its
`development` one only. They are built here with pymavlink's own message machinery, so that the endpoint's
`common` MAVLink object packs and signs them like every other message."""

from __future__ import annotations

import os
import struct
import subprocess
from functools import cache
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20 import development

from skytrack.service.modes import FlightMode

M = mavlink
MSG_ID_PROTOCOL_VERSION = 300
MSG_ID_AVAILABLE_MODES = development.MAVLINK_MSG_ID_AVAILABLE_MODES
MSG_ID_CURRENT_MODE = development.MAVLINK_MSG_ID_CURRENT_MODE
GIT_HASH_ENV = "SKYTRACK_GIT_HASH"  # set where the source tree is not a git checkout (the images)

# PX4's standard-mode mapping (src/modules/commander/ModeUtil/standard_modes.hpp); the rest are PX4's own
STANDARD_MODES = {
    FlightMode.POSCTL: development.MAV_STANDARD_MODE_POSITION_HOLD,
    FlightMode.ORBIT: development.MAV_STANDARD_MODE_ORBIT,
    FlightMode.ALTCTL: development.MAV_STANDARD_MODE_ALTITUDE_HOLD,
    FlightMode.MISSION: development.MAV_STANDARD_MODE_MISSION,
    FlightMode.RTL: development.MAV_STANDARD_MODE_SAFE_RECOVERY,
    FlightMode.LAND: development.MAV_STANDARD_MODE_LAND,
    FlightMode.TAKEOFF: development.MAV_STANDARD_MODE_TAKEOFF,
}


class HandBuiltMessage(mavlink.MAVLink_message):
    """A message no pymavlink dialect defines, packed and signed by pymavlink's own machinery. A subclass
    names its id, msgname, fieldnames (in wire order), crc_extra and the struct of its payload (`unpacker`);
    text fields are packed as UTF-8."""

    id: int
    msgname: str
    fieldnames: list[str]
    crc_extra: int
    unpacker: struct.Struct

    def __init__(self, *values) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field, self._instance_offset = None, -1
        for name, value in zip(self.fieldnames, values, strict=True):
            setattr(self, name, value)

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        values = (getattr(self, name) for name in self.fieldnames)
        body = self.unpacker.pack(*(v.encode() if isinstance(v, str) else v for v in values))
        return self._pack(mav, self.crc_extra, body, force_mavlink1=force_mavlink1)


class ProtocolVersionMessage(HandBuiltMessage):
    """PROTOCOL_VERSION: version, min_version, max_version (uint16), spec_version_hash and
    library_version_hash (uint8[8]); CRC extra 217, as MAVLink's minimal.xml defines it."""

    id = MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")


@cache
def git_hash() -> str:
    """The source's git commit as hex (SKYTRACK_GIT_HASH, else `git rev-parse` in the source tree), or ""
    when neither is known."""
    env = os.environ.get(GIT_HASH_ENV, "").strip().lower()
    if env:
        return env if all(c in "0123456789abcdef" for c in env) else ""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    text = out.stdout.strip()
    return text if out.returncode == 0 and len(text) >= 16 else ""


def custom_version_bytes(hex_hash: str) -> list[int]:
    """AUTOPILOT_VERSION.flight_custom_version as PX4 fills it: the first 16 hex digits of the git hash as
    a little-endian uint64 (MAVSDK's info plugin reads the bytes back to front into the hash's text)."""
    if len(hex_hash) < 16:
        return [0] * 8
    return list(int(hex_hash[:16], 16).to_bytes(8, "little"))


def protocol_version() -> ProtocolVersionMessage:
    """MAVLink 2 (200), also 1 (100), as PX4 answers MAV_CMD_REQUEST_PROTOCOL_VERSION."""
    return ProtocolVersionMessage(200, 100, 200, bytes(8), bytes(8))


def available_modes(index: int) -> list[mavlink.MAVLink_message]:
    """AVAILABLE_MODES for mode `index` (1-based), or for every mode when `index` is 0; [] out of range."""
    modes = list(FlightMode)
    chosen = range(1, len(modes) + 1) if index == 0 else [index] if 1 <= index <= len(modes) else []
    return [
        development.MAVLink_available_modes_message(
            len(modes),
            i,
            STANDARD_MODES.get(modes[i - 1], development.MAV_STANDARD_MODE_NON_STANDARD),
            modes[i - 1].custom_mode,
            0,
            modes[i - 1].label.encode(),
        )
        for i in chosen
    ]


def current_mode(mode: FlightMode) -> mavlink.MAVLink_message:
    standard = STANDARD_MODES.get(mode, development.MAV_STANDARD_MODE_NON_STANDARD)
    return development.MAVLink_current_mode_message(standard, mode.custom_mode, mode.custom_mode)
