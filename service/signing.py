"""The autopilot's side of MAVLink 2 message signing, as PX4 and ArduPilot do it.

Off until a key is given (`skytrack sitl --signing-key FILE`) or set with
SETUP_SIGNING. Once on, every message the vehicle sends is signed, and of what
it receives only frames signed with the key are acted on, except the few the
spec lets an autopilot take unsigned (PX4's list: RADIO_STATUS, ADSB_VEHICLE,
COLLISION); those never make their sender a peer. Replays are refused by the
spec's timestamp rules, over every link at once: a stream (link id, system,
component) must count up, and a new stream may start at most a minute behind
the vehicle's signing clock. The signature is checked before any timestamp is
believed, so a forged frame cannot push a stream's clock ahead.

SETUP_SIGNING is taken only over a secure link (PX4 and ArduPilot take it over
USB): from this machine (a loopback address), or signed with the current key;
never while armed. An all-zero key and timestamp turns signing off, as the spec
says. A new key is written to the key file when there is one, and the message
carrying it is neither forwarded nor written to the flight log.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from skytrack.ground import signing

UNSIGNED_ALLOWED = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink.MAVLINK_MSG_ID_COLLISION,
    }
)
NEW_STREAM_WINDOW = 60 * 100_000  # a new stream may start a minute behind our clock (10 µs units)
MAX_STREAMS = 256


@dataclass(frozen=True)
class Verdict:
    accept: bool  # act on it
    admit: bool  # its sender may become a peer (sent to)
    reason: str = ""  # why it was refused


OPEN = Verdict(True, True)
SIGNED = Verdict(True, True)
ALLOWED_UNSIGNED = Verdict(True, False)


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class SigningGate:
    """Checks what arrives, signs what leaves (through the endpoint's pymavlink sender)."""

    def __init__(self, key_file: Path | None, sender: mavlink.MAVLink) -> None:
        self.key_file = key_file
        self.sender = sender
        self.streams: dict[tuple[int, int, int], int] = {}
        self.refused: dict[str, int] = {}
        self.key: bytes | None = None
        self._use(signing.load_key(key_file) if key_file is not None else None)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def _use(self, key: bytes | None, timestamp: int = 0) -> None:
        self.key = key if key and any(key) else None
        self.streams.clear()
        s = self.sender.signing
        if self.key is None:
            s.secret_key, s.sign_outgoing = None, False
            return
        s.secret_key, s.sign_outgoing = self.key, True
        s.timestamp = max(s.timestamp, timestamp, signing.now_timestamp())

    def tick(self) -> None:
        """Keep the outgoing clock on the wall clock (pymavlink adds one per packet, slower than time)."""
        if self.key is not None:
            self.sender.signing.timestamp = max(self.sender.signing.timestamp, signing.now_timestamp())

    def check(self, msg: mavlink.MAVLink_message, count: bool = True) -> Verdict:
        """Whether to act on `msg` (refusals counted by reason unless `count` is False)."""
        if self.key is None:
            return OPEN
        frame = bytes(msg.get_msgbuf())
        if not signing.is_signed(frame):
            if msg.get_msgId() in UNSIGNED_ALLOWED:
                return ALLOWED_UNSIGNED
            return self._refuse("unsigned", count)
        link_id, stamp, sig = signing.signature_fields(frame)
        if signing.signature(self.key, frame[:-6]) != sig:
            return self._refuse("bad signature", count)
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(stream)
        if last is not None and stamp <= last:
            return self._refuse("replayed", count)
        if last is None:
            if stamp + NEW_STREAM_WINDOW < self.sender.signing.timestamp:
                return self._refuse("stale timestamp", count)
            if len(self.streams) >= MAX_STREAMS:
                del self.streams[min(self.streams, key=self.streams.get)]
        self.streams[stream] = stamp
        self.sender.signing.timestamp = max(self.sender.signing.timestamp, stamp)
        return SIGNED

    def _refuse(self, reason: str, count: bool = True) -> Verdict:
        if count:
            self.refused[reason] = self.refused.get(reason, 0) + 1
        return Verdict(False, False, reason)

    def setup(self, msg: mavlink.MAVLink_message, host: str, armed: bool) -> str:
        """Take a SETUP_SIGNING from `host`; returns what happened, for a STATUSTEXT."""
        signed = self.enabled and self.check(msg, count=False) is SIGNED
        if not (is_loopback(host) or signed):
            self._refuse("setup over an open link")
            return "Signing: setup refused, not a secure link"
        if armed:
            self._refuse("setup while armed")
            return "Signing: setup refused while armed"
        key = bytes(msg.secret_key)
        self._use(key, msg.initial_timestamp)
        if self.key_file is not None:
            signing.write_key(self.key_file, key)
        return "Signing: on" if self.enabled else "Signing: off"
