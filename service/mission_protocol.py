"""The mission micro-service (mission, geofence and rally items): uploads with retries, downloads, clear,
set current; as PX4's MavlinkMissionManager."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from skytrack.service.autopilot import Autopilot, CommandResult, Severity
from skytrack.service.geofence import validate_fence_item
from skytrack.service.mission import MAX_ITEMS, MissionItem, MissionResult, MissionType, validate_item

log = logging.getLogger("skytrack.mavlink")
M = mavlink

MISSION_RETRY_S = 0.25
MISSION_RETRIES = 8


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem]
    last_tx: float
    retries: int = 0


class MissionProtocol:
    """Mixed into MavlinkEndpoint, which provides `mav`, `send` and `_mission_current` (the telemetry's)."""

    autopilot: Autopilot
    mav: mavlink.MAVLink

    def _init_missions(self) -> None:
        self._upload: _Upload | None = None

    def _retry_upload(self) -> None:
        """Ask again for the item an upload waits for; give the upload up after MISSION_RETRIES."""
        up = self._upload
        if up is not None and time.monotonic() - up.last_tx > MISSION_RETRY_S:
            if up.retries >= MISSION_RETRIES:
                log.warning("mission upload from %s timed out", up.partner)
                self._upload = None
            else:
                up.retries += 1
                self._request_item(up)

    def _partner(self, msg: mavlink.MAVLink_message) -> tuple[int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent())

    def _mission_ack(self, partner: tuple[int, int], result: MissionResult, mission_type: int) -> None:
        self.send(self.mav.mission_ack_encode(partner[0], partner[1], int(result), mission_type))

    def _on_mission_count(self, msg: mavlink.MAVLink_message) -> None:
        partner = self._partner(msg)
        mtype = msg.mission_type
        if self._upload is not None and self._upload.partner != partner:
            # one transfer at a time, as PX4: another client's upload is refused, the first one goes on
            self.autopilot.say(Severity.WARNING, "Mission upload refused: another transfer is in progress")
            self._mission_ack(partner, MissionResult.DENIED, mtype)
            return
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
        self.send(
            self.mav.mission_request_int_encode(up.partner[0], up.partner[1], len(up.items), up.mission_type)
        )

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
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            x,
            y,
            msg.z,
            msg.mission_type,
        )
        result = (
            validate_item(item) if item.mission_type == MissionType.MISSION else validate_fence_item(item)
        )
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
        current = (
            1 if msg.seq == self.autopilot.mission_current and msg.mission_type == MissionType.MISSION else 0
        )
        if as_int:
            out = self.mav.mission_item_int_encode(
                partner[0],
                partner[1],
                it.seq,
                it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                it.mission_type,
            )
        else:
            out = self.mav.mission_item_encode(
                partner[0],
                partner[1],
                it.seq,
                it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x * 1e-7,
                it.y * 1e-7,
                it.z,
                it.mission_type,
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
