"""The autopilot's MAVLink 2 endpoint: PX4's mavlink module, in one place.

It owns the links, decodes what clients send into typed `Autopilot` calls,
streams telemetry at per-message rates (SET_MESSAGE_INTERVAL changes them),
runs the parameter and mission micro-services, forwards messages meant for
other components (the companion computer's camera-tracking commands), and
records every packet in both directions to a `.tlog`.

Bad input never escapes this module: a packet that fails to parse, has a bad
CRC or an unknown id is counted and dropped; with signing on (service/signing.py)
an unsigned, badly signed or replayed one is counted and refused; a command
with bad parameters is answered with the MAVLink refusal (DENIED, UNSUPPORTED, ...).
"""

from __future__ import annotations

import logging
import selectors
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from skytrack.service.autopilot import Autopilot, Severity
from skytrack.service.command_handlers import CommandHandlers
from skytrack.service.config import MavlinkConfig, TelemetryConfig
from skytrack.service.ftp_protocol import FtpProtocol
from skytrack.service.links import Peer, TcpServer, UdpLink
from skytrack.service.log_protocol import LogProtocol
from skytrack.service.mission_protocol import MissionProtocol
from skytrack.service.param_protocol import ParamProtocol
from skytrack.service.signing import SigningGate
from skytrack.service.telemetry import TelemetryStreams
from skytrack.service.tlog import TlogWriter
from skytrack.sim.camera import Gimbal
from skytrack.sim.faults import Faults

log = logging.getLogger("skytrack.mavlink")
REFUSED_LOG_S = 5.0
M = mavlink


class _Broadcast:
    """File-like sink pymavlink writes packed messages into: fans out to links and the tlog."""

    def __init__(self, endpoint: MavlinkEndpoint) -> None:
        self.endpoint = endpoint

    def write(self, buf: bytes) -> None:
        self.endpoint._send_raw(bytes(buf))


class MavlinkEndpoint(
    TelemetryStreams, CommandHandlers, ParamProtocol, MissionProtocol, LogProtocol, FtpProtocol
):
    """All of the autopilot's MAVLink: the links, routing and logging here; the streams, the command
    handlers and the parameter, mission, log and FTP micro-services from the mixins, one module each."""

    def __init__(
        self,
        autopilot: Autopilot,
        config: MavlinkConfig,
        telemetry: TelemetryConfig,
        tlog_path: Path | None = None,
        battery_cells: int = 3,
        gimbal: Gimbal | None = None,
        faults: Faults | None = None,
    ) -> None:
        self.autopilot = autopilot
        self.gimbal = gimbal
        self.faults = faults  # the simulator's injected failures (MAV_CMD_INJECT_FAILURE sets them)
        self.battery_cells = battery_cells
        self.config = config
        self.sysid = config.system_id or 1  # the SITL resolves it (flag, else MAV_SYS_ID)
        self.compid = 1
        self.mav = M.MAVLink(_Broadcast(self), srcSystem=self.sysid, srcComponent=self.compid)
        self.signing = SigningGate(config.signing_key, self.mav)  # a bad key file stops the start here
        self.tlog: TlogWriter | None = None
        self.links: list[UdpLink | TcpServer] = []
        self.selector = selectors.DefaultSelector()
        host = config.target_host
        self.links.append(UdpLink("gcs", (config.bind_host, config.gcs_local_port), (host, config.gcs_port)))
        self.links.append(UdpLink("api", (config.bind_host, config.api_local_port), (host, config.api_port)))
        self.links.append(
            UdpLink("onboard", (config.bind_host, config.onboard_local_port), (host, config.onboard_port))
        )
        for link in self.links:
            self.selector.register(link.sock, selectors.EVENT_READ, link)
        self.tcp: TcpServer | None = None
        if config.tcp_port:
            self.tcp = TcpServer("tcp", (config.bind_host, config.tcp_port), on_drop=self._forget_connection)
            self.links.append(self.tcp)
            self.selector.register(self.tcp.sock, selectors.EVENT_READ, "accept")
        # the flight log opens once every port is bound: a start that fails (a port in use) leaves none behind
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        self._init_streams(telemetry, gimbal)
        self._init_params()
        self._init_missions()
        self._init_logs(tlog_path.parent if tlog_path else None)
        self._init_ftp()
        self.stats = {"received": 0, "bad": 0, "refused": 0, "forwarded": 0, "sent": 0}
        self._refused_logged: dict[str, float] = {}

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
            if msg.get_type() == "BAD_DATA" or msg.get_type().startswith("UNKNOWN"):
                # a bad CRC, or an id this dialect does not know (its CRC cannot be checked): counted,
                # dropped, never logged as a message or forwarded
                self.stats["bad"] += 1
                continue
            if msg.get_msgId() == M.MAVLINK_MSG_ID_SETUP_SIGNING:
                self._on_setup_signing(peer, msg)  # carries a secret: never logged or forwarded
                continue
            verdict = self.signing.check(msg)
            if not verdict.accept:
                self.stats["refused"] += 1
                self._say_refused(peer, verdict.reason)
                continue
            if verdict.admit:
                peer.link.admit(peer)  # a valid (and, with signing on, signed) message: now it may be sent to
            self.stats["received"] += 1
            if self.tlog:
                self.tlog.write(msg.get_msgbuf())
            try:
                self._route(peer, msg)
            except Exception:  # a handler bug must never take the vehicle down
                log.exception("error handling %s from %s", msg.get_type(), peer.name)
            n += 1
        return n

    def _say_refused(self, peer: Peer, reason: str) -> None:
        """A message refused by signing: logged at most once every REFUSED_LOG_S per reason."""
        now = time.monotonic()
        if now - self._refused_logged.get(reason, -REFUSED_LOG_S) >= REFUSED_LOG_S:
            self._refused_logged[reason] = now
            log.warning(
                "signing: refused a message from %s (%s; %d refused so far)",
                peer.name,
                reason,
                sum(self.signing.refused.values()),
            )

    def _on_setup_signing(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if (msg.target_system, msg.target_component) not in ((self.sysid, self.compid), (self.sysid, 0)):
            return
        text = self.signing.setup(msg, peer.address[0], self.autopilot.armed)
        log.info("%s (SETUP_SIGNING from %s)", text, peer.name)
        self.autopilot.say(Severity.INFO if "refused" not in text else Severity.WARNING, text)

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
        self.signing.tick()
        while ap.statustexts:
            severity, text = ap.statustexts.popleft()
            self.send(self.mav.statustext_encode(severity, text.encode()[:50]))
        while ap.reached:
            self.send(self.mav.mission_item_reached_encode(ap.reached.popleft()))
        while ap.payload_commands:
            self._mission_payload_command(ap.payload_commands.popleft())
        self._point_gimbal_at_roi()
        self._send_due_streams(now_us)
        self._send_param_burst()
        self._retry_upload()
        self._send_log_chunks()
        if self.tcp:
            for conn in list(self.tcp.peers):
                self.tcp.flush(conn)
