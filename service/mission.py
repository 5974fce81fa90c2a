"""Mission items as the MAVLink mission protocol carries them, and their validation.

The autopilot stores three lists, one per MAV_MISSION_TYPE (mission, fence,
rally) so that ground stations that upload all three (QGroundControl does)
succeed; only the mission list is flown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum


class MissionType(IntEnum):
    MISSION = 0
    FENCE = 1
    RALLY = 2


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT values used in MISSION_ACK."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class Cmd(IntEnum):
    """The MAV_CMD values a mission may contain here."""

    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178
    DO_LAND_START = 189  # marks where the planned landing starts (MAV_CMD_DO_LAND_START jumps there)
    # done as the mission reaches them, as PX4's navigator does (the endpoint runs them: payload_commands)
    DO_SET_ROI_LOCATION = 195
    DO_SET_ROI_NONE = 197
    DO_SET_ROI = 201
    DO_MOUNT_CONTROL = 205
    DO_GIMBAL_MANAGER_PITCHYAW = 1000
    DO_GIMBAL_MANAGER_CONFIGURE = 1001
    # for a MAVLink camera: PX4 forwards them; the simulated camera streams all along: they change nothing
    DO_DIGICAM_CONTROL = 203
    DO_SET_CAM_TRIGG_DIST = 206
    IMAGE_START_CAPTURE = 2000
    IMAGE_STOP_CAPTURE = 2001
    DO_TRIGGER_CONTROL = 2003
    VIDEO_START_CAPTURE = 2500
    VIDEO_STOP_CAPTURE = 2501
    SET_CAMERA_MODE = 530
    SET_CAMERA_ZOOM = 531


PAYLOAD_COMMANDS = frozenset(
    {
        Cmd.DO_SET_ROI_LOCATION,
        Cmd.DO_SET_ROI_NONE,
        Cmd.DO_SET_ROI,
        Cmd.DO_MOUNT_CONTROL,
        Cmd.DO_GIMBAL_MANAGER_PITCHYAW,
        Cmd.DO_GIMBAL_MANAGER_CONFIGURE,
        Cmd.DO_DIGICAM_CONTROL,
        Cmd.DO_SET_CAM_TRIGG_DIST,
        Cmd.IMAGE_START_CAPTURE,
        Cmd.IMAGE_STOP_CAPTURE,
        Cmd.DO_TRIGGER_CONTROL,
        Cmd.VIDEO_START_CAPTURE,
        Cmd.VIDEO_STOP_CAPTURE,
        Cmd.SET_CAMERA_MODE,
        Cmd.SET_CAMERA_ZOOM,
    }
)


class Frame(IntEnum):
    GLOBAL = 0
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6


POSITION_COMMANDS = {
    Cmd.NAV_WAYPOINT,
    Cmd.NAV_LOITER_UNLIM,
    Cmd.NAV_LOITER_TIME,
    Cmd.NAV_LAND,
    Cmd.NAV_TAKEOFF,
}
MAX_ITEMS = 500


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT: x, y are degrees * 1e7, z metres (frame decides the datum)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MissionType.MISSION

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_position(self) -> bool:
        # PX4 treats 0/0 in takeoff and land items as "here".
        return not (self.x == 0 and self.y == 0)


def validate_item(item: MissionItem) -> MissionResult:
    """Why an uploaded item is refused, or ACCEPTED."""
    if item.mission_type != MissionType.MISSION:
        return MissionResult.ACCEPTED  # fence and rally items are stored, not flown
    try:
        cmd = Cmd(item.command)
    except ValueError:
        return MissionResult.UNSUPPORTED
    if cmd in POSITION_COMMANDS:
        if item.frame not in (
            Frame.GLOBAL,
            Frame.GLOBAL_RELATIVE_ALT,
            Frame.GLOBAL_INT,
            Frame.GLOBAL_RELATIVE_ALT_INT,
        ):
            return MissionResult.UNSUPPORTED_FRAME
        if not -90e7 <= item.x <= 90e7:
            return MissionResult.INVALID_PARAM5_X
        if not -180e7 <= item.y <= 180e7:
            return MissionResult.INVALID_PARAM6_Y
        if not math.isfinite(item.z) or abs(item.z) > 1e5:
            return MissionResult.INVALID_PARAM7
    if cmd is Cmd.NAV_LOITER_TIME and not (math.isfinite(item.param1) and item.param1 >= 0):
        return MissionResult.INVALID_PARAM1
    if cmd is Cmd.NAV_WAYPOINT and math.isfinite(item.param1) and item.param1 < 0:
        return MissionResult.INVALID_PARAM1
    if cmd is Cmd.DO_CHANGE_SPEED and not (math.isfinite(item.param2) and item.param2 > -2):
        return MissionResult.INVALID
    return MissionResult.ACCEPTED
