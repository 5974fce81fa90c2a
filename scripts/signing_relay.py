"""A MAVLink 2 signing relay for clients that cannot sign, such as MAVSDK.

Standalone, as the scripts are (they need nothing of skytrack but MAVLink).
MAVSDK has no message signing. Against a vehicle that requires it, the
scripts connect MAVSDK to this relay on the loopback interface instead: what
MAVSDK sends is signed with the key and passed on, what the vehicle sends comes
back as it is (MAVSDK reads signed frames without checking them). It does
what MAVProxy's `signing` module does for a ground station behind it.

    relay = SigningRelay("udpin://0.0.0.0:14540", key).start()
    await mavsdk.add_any_connection(relay.client_url)   # udpout://127.0.0.1:PORT
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from pathlib import Path
from urllib.parse import urlparse

from pymavlink.dialects.v20 import common as mavlink


def read_key(path: Path) -> bytes:
    """The 32-byte key in a key file (64 hex characters, as `skytrack signing-key` writes it)."""
    text = Path(path).read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ValueError(f"signing key file {path}: expected 64 hexadecimal characters")
    return key


def now_timestamp() -> int:
    """The signing clock: 10 µs units since 2015-01-01 GMT (the MAVLink signing spec)."""
    return int((time.time() - 1420070400) * 100_000)


class SigningRelay:
    def __init__(self, vehicle_url: str, key: bytes) -> None:
        url = urlparse(vehicle_url)
        if url.scheme not in ("udpin", "udpout") or url.port is None:
            raise ValueError(f"signing relay: {vehicle_url!r} is not udpin://HOST:PORT or udpout://HOST:PORT")
        self.vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_addr: tuple[str, int] | None = None
        self._learn_vehicle = url.scheme == "udpin"  # udpin: the vehicle is whoever sends to us
        if url.scheme == "udpin":
            self.vehicle.bind((url.hostname or "0.0.0.0", url.port))
        else:
            self.vehicle.bind(("0.0.0.0", 0))
            self.vehicle_addr = (socket.gethostbyname(url.hostname or "127.0.0.1"), url.port)
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.bind(("127.0.0.1", 0))
        self.client_addr: tuple[str, int] | None = None
        self.client_url = f"udpout://127.0.0.1:{self.client.getsockname()[1]}"
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.signer = mavlink.MAVLink(None)
        self.signer.signing.secret_key = key
        self.signer.signing.sign_outgoing = True
        self.signer.signing.link_id = 1
        self.signed = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="signing-relay", daemon=True)

    def start(self) -> SigningRelay:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.vehicle.close()
        self.client.close()

    def sign(self, datagram: bytes) -> list[bytes]:
        """Each message of a client datagram, signed, with the client's system, component and sequence."""
        out = []
        for msg in self.parser.parse_buffer(datagram) or []:
            if msg.get_type() == "BAD_DATA" or msg.get_type().startswith("UNKNOWN"):
                continue
            self.signer.srcSystem, self.signer.srcComponent = msg.get_srcSystem(), msg.get_srcComponent()
            self.signer.seq = msg.get_seq()
            self.signer.signing.timestamp = max(self.signer.signing.timestamp, now_timestamp())
            out.append(bytes(msg.pack(self.signer)))
        return out

    def _run(self) -> None:
        with selectors.DefaultSelector() as sel:
            sel.register(self.vehicle, selectors.EVENT_READ, "vehicle")
            sel.register(self.client, selectors.EVENT_READ, "client")
            while not self._stop.is_set():
                for key, _ in sel.select(0.2):
                    try:
                        data, addr = key.fileobj.recvfrom(65535)
                    except OSError:
                        continue
                    if key.data == "vehicle":
                        if self._learn_vehicle:
                            self.vehicle_addr = addr
                        if self.client_addr is not None:
                            self._send(self.client, data, self.client_addr)
                    else:
                        self.client_addr = addr
                        if self.vehicle_addr is not None:
                            for frame in self.sign(data):
                                self.signed += 1
                                self._send(self.vehicle, frame, self.vehicle_addr)

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass  # UDP: a full buffer or nobody there drops it, as a radio would
