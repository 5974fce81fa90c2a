"""`skytrack agent`: the companion computer, live over MAVLink and Zenoh.

It sees only what a real companion computer sees: camera frames on Zenoh and
the autopilot over MAVLink (any URL pymavlink takes: `udpin:0.0.0.0:14030`,
`tcp:HOST:5760`, `/dev/ttyACM0,921600`). A ground station selects the target
with MAV_CMD_CAMERA_TRACK_RECTANGLE or MAV_CMD_CAMERA_TRACK_POINT (and stops
with MAV_CMD_CAMERA_STOP_TRACKING) addressed to this camera component; the
agent acknowledges, reports CAMERA_TRACKING_IMAGE_STATUS, tracks the target
in every frame, streams body-frame velocity setpoints from its policy, and
switches the autopilot to OFFBOARD once setpoints flow (as PX4 requires).

Safety: when the pilot switches the autopilot out of OFFBOARD, the agent stops
commanding until the next track command; on target loss it holds and yaws
slowly to search; without frames (Zenoh) or autopilot heartbeats (MAVLink)
for a second it stops commanding (PX4 then holds) and reconnects.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import threading
import time
from collections import deque
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from skytrack.agent.config import AgentConfig  # noqa: E402, F401  (the live agent's configuration)
from skytrack.agent.detector_check import DetectorChecked  # noqa: E402
from skytrack.agent.flight import Telemetry, VelocityCommand  # noqa: E402
from skytrack.agent.ground_plane import CameraView  # noqa: E402
from skytrack.agent.interfaces import Policy  # noqa: E402
from skytrack.agent.policies import policy_entry, require_weights  # noqa: E402
from skytrack.agent.trackers import make_tracker  # noqa: E402
from skytrack.ground import wire  # noqa: E402
from skytrack.ground.signing import load_key, now_timestamp  # noqa: E402
from skytrack.ground.zenoh_io import open_session  # noqa: E402

log = logging.getLogger("skytrack.agent")
PX4_OFFBOARD = 6
PX4_HOLD = (4, 3)  # AUTO.LOITER: main and sub mode
SEARCH_YAW_RATE = math.radians(10.0)
# The autopilot link is up while any message of the autopilot arrives (it streams telemetry at 10 Hz and
# more; its HEARTBEAT tells which system it is), with MAVSDK's timeout. On heartbeats alone with 1.5 s, one
# heartbeat 0.6 s late on a loaded machine stopped the setpoints and the offboard-loss failsafe took Hold.
LINK_TIMEOUT_S = 3.0
FRAME_TIMEOUT_S = 1.0
OFFBOARD_CONFIRM_S = 3.0  # a heartbeat must show OFFBOARD this soon after we asked for it
LOST_AFTER_S = 1.0
SOURCE_LOCK_S = 2.0  # frames from the publisher followed; another one is taken only after this much silence
MIN_SIDE, MAX_SIDE = 32, 2048  # frames the agent tracks, pixels a side; others are dropped and counted
DROP_LOG_S = 5.0
ZENOH_RETRY_S = 2.0


def to_bgr(image, encoding):
    """Any documented raw encoding as the trackers' BGR8 (a copy: the sample's buffer is Zenoh's)."""
    import cv2

    if encoding is wire.Encoding.RGB8:
        return cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if encoding is wire.Encoding.MONO8:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    return image.copy()


def _describe(source: tuple[str, int] | None) -> str:
    return "a publisher without a source id" if source is None else f"publisher {source[0][:8]}/{source[1]}"


class LiveAgent:
    def __init__(self, config: AgentConfig) -> None:
        entry = policy_entry(config.policy)
        if not entry.live:
            raise ValueError(f"policy {config.policy!r} is for evaluation only, not for a live vehicle")
        if entry.weights is not None:
            require_weights(entry.weights)
        self.config = config
        self._signing_key = load_key(config.signing_key) if config.signing_key is not None else None
        self._frame_lock = threading.Lock()
        self._frame: tuple[wire.FrameHeader, object] | None = None
        self._frame_rx = 0.0
        self.frames_dropped = 0
        self._drop_logged: dict[str, float] = {}
        self.frames_received = 0
        self._status_write_failed = False
        self._source: tuple[str, int] | None = None  # the camera publisher followed: Zenoh id, entity id
        self._source_seq = -1
        self._source_rx = 0.0
        self._last_status_file = 0.0
        self.session = self._open_zenoh(config)
        self._zenoh_ok: bool | None = None  # None: not yet known
        self._zenoh_checked = 0.0
        self._link_said: bool | None = None
        self._sub = self.session.declare_subscriber(wire.image_key(config.vehicle), self._on_frame)
        self._track_pub = self.session.declare_publisher(wire.track_key(config.vehicle))
        self.conn = self._connect()
        self._reconnect_tried = self._reconnect_said = -1e9
        self.detector = self._checker = None
        if config.detector != "none":
            from skytrack.agent.detector import make_detector

            self.detector = make_detector(None if config.detector == "sim" else Path(config.detector))
        if config.auto_acquire is not None and self.detector is None:
            raise ValueError("--auto-acquire needs a detector")
        self._auto_done = False  # auto acquisition fires once per arming
        self._armed = False
        self._last_detect = 0.0
        self._point = None  # (x, y, r) of a TRACK_POINT request, normalised
        self.tracker = None
        self.policy: Policy | None = None
        self.state = "idle"  # idle | pending | tracking | lost
        self._request = None  # normalised (x0, y0, x1, y1) from the ground station
        self.box = None
        self.confidence = 0.0
        self.engaged = False
        self._sent = 0
        self._offboard_requested: float | None = None  # when we asked for OFFBOARD (None: not yet)
        self._offboard_seen = False  # a heartbeat has shown OFFBOARD since
        self._lost_since: float | None = None
        self._last_hb_tx = 0.0
        self._last_status_tx = 0.0
        self._autopilot_seen = 0.0
        self._autopilot_system: int | None = None  # from its first HEARTBEAT
        self.mode = (0, 0)
        self.telemetry = Telemetry((0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, 0.0)
        self.latencies_ms: deque[float] = deque(maxlen=20000)  # frame published -> setpoint sent, the latest
        self.setpoints_sent = 0
        self._stop = threading.Event()
        self._started = time.monotonic()
        self._frame_size = (0, 0)

    # ------------------------------------------------------------------ links

    def _open_zenoh(self, config: AgentConfig):
        """The Zenoh session; in client mode a router that cannot be reached is said at once and retried
        every ZENOH_RETRY_S (the agent starts once it answers), never a traceback."""
        attempt = 0
        while True:
            try:
                return open_session(config.zenoh)
            except ValueError:  # a Zenoh configuration file that cannot be read: no retry mends that
                raise
            except Exception as exc:  # zenoh.ZError: nothing listens there (yet)
                if attempt % 5 == 0:
                    log.warning(
                        "Zenoh: cannot reach %s (%s); retrying every %.0f s",
                        ", ".join(config.zenoh.connect) or "a router",
                        str(exc).split(" at ", 1)[0],
                        ZENOH_RETRY_S,
                    )
                attempt += 1
                time.sleep(ZENOH_RETRY_S)

    def _watch_links(self, now: float, link_ok: bool) -> None:
        """Say at once when the autopilot or every Zenoh peer is unreachable, and when they come back."""
        started = now - self._started > LINK_TIMEOUT_S
        if started and link_ok != self._link_said:
            if link_ok:
                log.info("autopilot link up on %s", self.config.mavlink)
            else:
                log.warning(
                    "no autopilot on %s (nothing from it for %.1f s); still listening",
                    self.config.mavlink,
                    LINK_TIMEOUT_S,
                )
            self._link_said = link_ok
        if started and now - self._zenoh_checked > 1.0:
            self._zenoh_checked = now
            info = self.session.info
            ok = bool(list(info.peers_zid()) or list(info.routers_zid()))
            if ok != self._zenoh_ok:
                if ok:
                    log.info("Zenoh: connected")
                elif self.config.zenoh.connect:
                    log.warning(
                        "Zenoh: no peer reached at %s; retrying", ", ".join(self.config.zenoh.connect)
                    )
                else:
                    log.warning(
                        "Zenoh: no peer found yet (listening on %s)", ", ".join(self.config.zenoh.listen)
                    )
                self._zenoh_ok = ok

    def _connect(self):
        conn = mavutil.mavlink_connection(
            self.config.mavlink,
            source_system=1,
            source_component=self.config.component_id,
            dialect="common",
            autoreconnect=True,
        )
        if self._signing_key is not None:
            conn.setup_signing(self._signing_key, sign_outgoing=True, initial_timestamp=now_timestamp())
        return conn

    def _reconnect(self, error: Exception) -> None:
        now = time.monotonic()
        if now - self._reconnect_tried < 1.0:
            return
        self._reconnect_tried = now
        try:
            conn = self._connect()
        except (
            Exception
        ) as exc:  # the autopilot's host does not resolve, the network is down: try again later
            if now - self._reconnect_said > 10.0:
                self._reconnect_said = now
                log.warning(
                    "MAVLink link error (%s); cannot reopen %s (%s), retrying",
                    error,
                    self.config.mavlink,
                    exc,
                )
            return
        log.warning("MAVLink link error (%s); reopened %s", error, self.config.mavlink)
        try:
            self.conn.close()
        except Exception:  # the broken link may not close cleanly
            pass
        self.conn = conn

    def _drop(self, reason: str) -> None:
        """A frame the agent cannot track: counted, and said at most once every DROP_LOG_S per reason."""
        self.frames_dropped += 1
        now = time.monotonic()
        if now - self._drop_logged.get(reason, -DROP_LOG_S) >= DROP_LOG_S:
            self._drop_logged[reason] = now
            log.warning("dropping frames: %s (%d dropped so far)", reason, self.frames_dropped)

    def _on_frame(self, sample) -> None:
        try:
            header, image = wire.decode_frame(sample.payload.to_bytes(), sample.attachment.to_bytes())
        except (wire.WireError, AttributeError) as exc:
            self._drop(str(exc).split(":", 1)[-1].strip() if isinstance(exc, wire.WireError) else "no header")
            return
        if not (MIN_SIDE <= header.width <= MAX_SIDE and MIN_SIDE <= header.height <= MAX_SIDE):
            self._drop(f"{header.width}x{header.height} is outside {MIN_SIDE}..{MAX_SIDE} pixels a side")
            return
        refused = self._check_source(getattr(sample, "source_info", None), header.seq)
        if refused:
            self._drop(refused)
            return
        image = to_bgr(image, header.encoding)
        with self._frame_lock:
            self._frame = (header, image)
            self._frame_rx = time.monotonic()
            self.frames_received += 1

    def _check_source(self, source_info, seq: int) -> str | None:
        """Frames come from the one publisher the agent locked onto, in order: another publisher on the
        camera key (the Zenoh source id differs) or a frame number that does not count up is refused. The
        lock moves to a new publisher only once the followed one has been silent for SOURCE_LOCK_S (a
        restarted simulator is followed again)."""
        source = None if source_info is None else (str(source_info.source_id.zid), source_info.source_id.eid)
        now = time.monotonic()
        if self._source_rx and now - self._source_rx < SOURCE_LOCK_S:
            if source != self._source:
                followed = _describe(self._source)
                return f"frames from another publisher ({_describe(source)}; following {followed})"
            if seq <= self._source_seq:
                return f"a frame out of order or repeated (#{seq} after #{self._source_seq})"
        elif source != self._source or not self._source_rx:
            log.info("camera: following frames from %s", _describe(source))
        self._source, self._source_seq, self._source_rx = source, seq, now
        return None

    def _take_frame(self):
        with self._frame_lock:
            f, self._frame = self._frame, None
            return f

    # ------------------------------------------------------------------ MAVLink in

    def _poll_mavlink(self) -> None:
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except Exception as exc:  # a link that broke (a network gone): reopen it, once a second at most
                self._reconnect(exc)
                return
            if msg is None:
                return
            t = msg.get_type()
            if msg.get_srcComponent() == 1 and msg.get_srcSystem() == self._autopilot_system:
                self._autopilot_seen = time.monotonic()
            if t == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                if msg.get_srcSystem() != self._autopilot_system:
                    # a component of that vehicle: its system id (MAV_SYS_ID, PX4 SITL's instance N + 1)
                    self.conn.mav.srcSystem = msg.get_srcSystem()
                self._autopilot_system = msg.get_srcSystem()
                self._autopilot_seen = time.monotonic()
                armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                if not armed:
                    self._auto_done = False
                self._armed = armed
                new_mode = ((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
                if self.engaged:
                    if new_mode[0] == PX4_OFFBOARD:
                        self._offboard_seen = True
                    elif self._offboard_seen:
                        log.info("pilot left OFFBOARD: stop commanding until the next track command")
                        self._disengage()
                    elif (
                        self._offboard_requested is not None
                        and time.monotonic() - self._offboard_requested > OFFBOARD_CONFIRM_S
                    ):
                        log.warning(
                            "the autopilot did not enter OFFBOARD: stop commanding until the next track "
                            "command"
                        )
                        self._disengage()
                self.mode = new_mode
            elif t == "LOCAL_POSITION_NED":
                tel = self.telemetry
                self.telemetry = Telemetry(
                    (msg.vx, msg.vy, msg.vz), -msg.z, tel.roll, tel.pitch, tel.yaw, tel.yaw_rate
                )
            elif t == "ATTITUDE":
                tel = self.telemetry
                self.telemetry = Telemetry(
                    tel.velocity_ned, tel.altitude_m, msg.roll, msg.pitch, msg.yaw, msg.yawspeed
                )
            elif t == "COMMAND_LONG" and msg.target_component == self.config.component_id:
                self._on_command(msg)

    def _on_command(self, msg) -> None:
        c = msg.command
        result = M.MAV_RESULT_ACCEPTED
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        if c == M.MAV_CMD_CAMERA_TRACK_RECTANGLE:
            x0, y0, x1, y1 = p
            if not all(0.0 <= v <= 1.0 for v in p) or x1 <= x0 or y1 <= y0:
                result = M.MAV_RESULT_DENIED
            else:
                self._start((x0, y0, x1, y1))
        elif c == M.MAV_CMD_CAMERA_TRACK_POINT:
            x, y, r = p[:3]
            if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 and 0.0 < r <= 0.5):
                result = M.MAV_RESULT_DENIED
            else:
                self._start(
                    (max(0.0, x - r), max(0.0, y - r), min(1.0, x + r), min(1.0, y + r)), point=(x, y, r)
                )
        elif c == M.MAV_CMD_CAMERA_STOP_TRACKING:
            self._disengage()
            self.state = "idle"
        elif c == M.MAV_CMD_REQUEST_MESSAGE and int(p[0]) == M.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            self.conn.mav.command_ack_send(c, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
            self._send_camera_information()
            return
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        self.conn.mav.command_ack_send(c, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _send_camera_information(self) -> None:
        """What a ground station (MAVSDK's camera plugin, QGroundControl) discovers us by."""
        flags = M.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | M.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
        w, h = self._frame_size
        self.conn.mav.camera_information_send(
            int((time.monotonic() - self._started) * 1000),
            list(b"skytrack".ljust(32, b"\0")),
            list(b"tracking agent".ljust(32, b"\0")),
            0,
            float("nan"),
            float("nan"),
            float("nan"),
            w,
            h,
            0,
            flags,
            0,
            b"",
            0,
            0,
        )

    def _start(self, rect, point=None) -> None:
        self._request = rect
        self._point = point
        self.state = "pending"
        self.engaged = True
        self._sent = 0
        self._offboard_requested = None
        self._offboard_seen = False

    def _disengage(self) -> None:
        self.engaged = False
        self._sent = 0
        self._offboard_requested = None
        self._offboard_seen = False

    # ------------------------------------------------------------------ the loop

    def step(self) -> None:
        now = time.monotonic()
        self._poll_mavlink()
        if now - self._last_hb_tx > 1.0:
            self._last_hb_tx = now
            self.conn.mav.heartbeat_send(M.MAV_TYPE_CAMERA, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        link_ok = now - self._autopilot_seen < LINK_TIMEOUT_S
        self._watch_links(now, link_ok)
        frames_ok = now - self._frame_rx < FRAME_TIMEOUT_S
        frame = self._take_frame()
        if frame is not None:
            self._on_new_frame(*frame, command=link_ok and frames_ok)
        if now - self._last_status_tx > 0.2:
            self._last_status_tx = now
            self._send_status()
        if self.config.status_file is not None and now - self._last_status_file > 1.0:
            self._last_status_file = now
            self._write_status_file(now, link_ok)

    def _on_new_frame(self, header, image, command: bool) -> None:
        w, h = header.width, header.height
        self._frame_size = (w, h)
        if self.state == "idle" and self.config.auto_acquire and not self._auto_done:
            self._maybe_auto_acquire(image)
        if self.state == "pending" and self._request is not None:
            x0, y0, x1, y1 = self._request
            box = (x0 * w, y0 * h, (x1 - x0) * w, (y1 - y0) * h)
            if self._point is not None and self.detector is not None:
                # a point: the detection under it gives the box (else the point's square)
                from skytrack.agent.detector import nearest

                px, py, r = self._point
                found = nearest(
                    self.detector.detect(image), (px * w, py * h), max_distance=max(2 * r * w, 40.0)
                )
                if found is not None:
                    box = found.box
            self.tracker = make_tracker(self.config.tracker)
            if isinstance(self.tracker, DetectorChecked):  # checked by the agent's detector, or not at all
                self.tracker.detector = self._check_detector(
                    simulated=all(map(math.isfinite, header.position))
                )
            self.tracker.see_camera(CameraView.from_header(header))
            self.tracker.init(image, box)
            self.policy = policy_entry(self.config.policy).build(w, h, self.config.altitude_m)
            self.box, self.confidence, self.state = box, 1.0, "tracking"
            self._lost_since = None
            return
        if self.state not in ("tracking", "lost"):
            return
        self.tracker.see_camera(CameraView.from_header(header))  # (None: a real camera without a pose)
        box, conf = self.tracker.update(image)
        now = time.monotonic()
        if conf > 0:
            self.box, self.confidence, self.state, self._lost_since = box, conf, "tracking", None
        else:
            self._lost_since = self._lost_since or now
            self.confidence = 0.0
            if now - self._lost_since > LOST_AFTER_S:
                self.state = "lost"
        if self.state == "lost":
            cmd = VelocityCommand(0.0, 0.0, 0.0, SEARCH_YAW_RATE)  # hold and search
        else:
            seen = dataclasses.replace(self.telemetry, time_s=header.time_us / 1e6)  # the frame's time
            cmd = self.policy.act(self.box if conf > 0 else None, conf, seen)
        self._track_pub.put(
            json.dumps(
                {
                    "seq": header.seq,
                    "time_us": header.time_us,
                    "box": list(self.box) if self.state == "tracking" else None,
                    "confidence": self.confidence,
                    "action": self.state,
                }
            )
        )
        if command and self.engaged:
            self._send_setpoint(cmd)
            self.latencies_ms.append((time.time_ns() - header.publish_ns) / 1e6)
            self.setpoints_sent += 1

    def _check_detector(self, simulated: bool = True):
        """The detector check's: the agent's detector at the check's low threshold (a dim target still
        scores), made once; None with --detector none, and for the simulator's detector on a real camera's
        frames (their pose is NaN): trained on the simulator's, it checked real footage wrongly (training
        clips: AUC 0.640 against 0.713 unchecked, docs/tracking.md)."""
        if self.detector is None:
            return None
        if self.config.detector == "sim" and not simulated:
            log.info(
                "a real camera: the simulator's detector does not check the track (--detector ONNX does)"
            )
            return None
        if self._checker is None:
            from skytrack.agent import detector_check
            from skytrack.agent.detector import make_detector

            path = None if self.config.detector == "sim" else Path(self.config.detector)
            self._checker = make_detector(path, threshold=detector_check.DETECT_THRESHOLD)
        return self._checker

    def _maybe_auto_acquire(self, image) -> None:
        """Hovering (armed, Hold, airborne) and asked to acquire by itself: the nearest target of the
        class."""
        from skytrack.agent.detector import nearest

        now = time.monotonic()
        hovering = self._armed and self.mode == PX4_HOLD and self.telemetry.altitude_m > 3.0
        if not hovering or now - self._last_detect < 0.5:
            return
        self._last_detect = now
        h, w = image.shape[:2]
        found = nearest(self.detector.detect(image), (w / 2, h / 2), kind=self.config.auto_acquire)
        if found is not None:
            x, y, bw, bh = found.box
            log.info(
                "auto-acquired a %s at %s (score %.2f)",
                found.kind,
                tuple(round(v) for v in found.box),
                found.score,
            )
            self._auto_done = True
            self._start((max(0.0, x / w), max(0.0, y / h), min(1.0, (x + bw) / w), min(1.0, (y + bh) / h)))

    @property
    def autopilot_system(self) -> int:
        """The autopilot's system id, from its HEARTBEAT (1 until one arrives)."""
        return self._autopilot_system or 1

    def _send_setpoint(self, cmd: VelocityCommand) -> None:
        mask = 0b0000_0101_1100_0111  # velocity + yaw rate (ignore position, acceleration, yaw)
        self.conn.mav.set_position_target_local_ned_send(
            0,
            self.autopilot_system,
            1,
            M.MAV_FRAME_BODY_NED,
            mask,
            0,
            0,
            0,
            cmd.forward,
            cmd.right,
            cmd.down,
            0,
            0,
            0,
            0,
            cmd.yaw_rate,
        )
        self._sent += 1
        if (
            self._offboard_requested is None
            and self._sent >= self.config.setpoints_before_offboard
            and self.mode[0] != PX4_OFFBOARD
        ):
            self.conn.mav.command_long_send(
                self.autopilot_system,
                1,
                M.MAV_CMD_DO_SET_MODE,
                0,
                M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                PX4_OFFBOARD,
                0,
                0,
                0,
                0,
                0,
            )
            # heartbeats sent before the switch may still arrive: only one showing OFFBOARD confirms it,
            # and only leaving OFFBOARD after that is the pilot taking over
            self._offboard_requested = time.monotonic()

    def _send_status(self) -> None:
        w, h = self._frame_size
        tracking = self.state == "tracking" and self.box is not None and w > 0
        nan = float("nan")
        if tracking:
            x, y, bw, bh = self.box
            args = (
                M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
                M.CAMERA_TRACKING_MODE_RECTANGLE,
                M.CAMERA_TRACKING_TARGET_DATA_IN_STATUS,
                (x + bw / 2) / w,
                (y + bh / 2) / h,
                nan,
                x / w,
                y / h,
                (x + bw) / w,
                (y + bh) / h,
            )
        else:
            status = (
                M.CAMERA_TRACKING_STATUS_FLAGS_ERROR
                if self.state == "lost"
                else M.CAMERA_TRACKING_STATUS_FLAGS_IDLE
            )
            args = (status, M.CAMERA_TRACKING_MODE_NONE, 0, nan, nan, nan, nan, nan, nan, nan)
        self.conn.mav.camera_tracking_image_status_send(*args)

    def reported_state(self, now: float, link_ok: bool) -> str:
        """The state to tell others: never "tracking" without fresh frames and a live autopilot link."""
        if self.state in ("tracking", "lost"):
            if now - self._frame_rx >= FRAME_TIMEOUT_S:
                return "stalled: no frames"
            if not link_ok:
                return "stalled: no autopilot link"
        return self.state

    def _write_status_file(self, now: float, link_ok: bool) -> None:
        status = {
            "written": time.time(),
            "frames": self.frames_received,
            "last_frame_age_s": now - self._frame_rx if self.frames_received else None,
            "autopilot_link": link_ok,
            "frames_dropped": self.frames_dropped,
            "state": self.reported_state(now, link_ok),
            "engaged": self.engaged,
            **self.summary(),
        }
        path = self.config.status_file
        tmp = path.with_name(path.name + ".tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)  # a folder of its own (one per vehicle)
            tmp.write_text(json.dumps(status))
            tmp.replace(path)  # readers never see half a file
        except OSError as exc:
            if not self._status_write_failed:  # said once, not once a second
                log.warning("cannot write %s: %s", path, exc)
            self._status_write_failed = True
        else:
            self._status_write_failed = False

    def run(self, duration_s: float | None = None) -> dict:
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self._stop.set())
        start = time.monotonic()
        try:
            while not self._stop.is_set() and (duration_s is None or time.monotonic() - start < duration_s):
                try:
                    self.step()
                except Exception:  # keep the companion computer up; stop commanding until asked again
                    log.exception("agent step failed; disengaging")
                    self._disengage()
                time.sleep(0.002)
        finally:
            self.close()
        return self.summary()

    def summary(self) -> dict:
        import numpy as np

        lat = np.array(self.latencies_ms) if self.latencies_ms else np.array([float("nan")])
        return {
            "setpoints": self.setpoints_sent,
            "latency_ms_p50": float(np.percentile(lat, 50)),
            "latency_ms_p99": float(np.percentile(lat, 99)),
            "state": self.state,
        }

    def close(self) -> None:
        try:
            self._sub.undeclare()
            self._track_pub.undeclare()
            self.session.close()
        except Exception:
            pass
        self.conn.close()
