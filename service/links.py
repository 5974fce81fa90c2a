"""MAVLink transports as PX4 SITL lays them out, plus what Docker needs.

A `UdpLink` is bound to a local port and sends to a fixed remote (PX4 SITL:
18570 -> 14550 for ground stations, 14580 -> 14540 for the offboard API,
14280 -> 14030 for the onboard payload: the companion computer).
Unlike PX4 it also answers any client that sends to it, so a client behind
Docker's port publishing can connect with `udpout://HOST:14580`, but as PX4
keeps its peers: an address becomes a peer, one the link sends to, only once it
has sent a valid MAVLink message of a known id (the endpoint admits it), so a
forged datagram draws nothing back; at most MAX_PEERS a link, the one heard
from longest ago evicted. `TcpServer` accepts up to MAX_TCP_CLIENTS on 5760.
Every peer has its own parser, and a slow or vanished peer never blocks the
sender: its datagrams are dropped.
"""

from __future__ import annotations

import errno
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

PEER_TIMEOUT_S = 10.0
TCP_OUT_LIMIT = 1 << 20
MAX_PEERS = 16  # admitted UDP peers per link (the link's fixed remote not counted)
MAX_CANDIDATES = 64  # addresses heard from but not (yet) admitted, parsed but never sent to
MAX_TCP_CLIENTS = 16


def new_parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


@dataclass(eq=False)
class Peer:
    """One client: where it is, how to parse what it sends, when it last spoke."""

    link: UdpLink | TcpServer
    address: tuple[str, int]
    parser: mavlink.MAVLink = field(default_factory=new_parser)
    last_rx: float = field(default_factory=time.monotonic)
    sock: socket.socket | None = None  # TCP only
    out: bytearray = field(default_factory=bytearray)  # TCP only

    @property
    def name(self) -> str:
        return f"{self.link.name}:{self.address[0]}:{self.address[1]}"


class UdpLink:
    def __init__(self, name: str, bind: tuple[str, int], remote: tuple[str, int] | None) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.remote = remote
        self.peers: dict[tuple[str, int], Peer] = {}  # sent to
        self.candidates: dict[tuple[str, int], Peer] = {}  # heard from, not yet admitted: never sent to
        self.evicted = 0
        if remote is not None:
            self.peers[remote] = Peer(self, remote, last_rx=float("inf"))

    def receive(self) -> list[tuple[Peer, bytes]]:
        got = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            except ConnectionRefusedError:
                continue  # ICMP port unreachable from an earlier send: nobody listens there (yet)
            except OSError:
                break
            peer = self.peers.get(addr) or self.candidates.get(addr)
            if peer is None:
                if len(self.candidates) >= MAX_CANDIDATES:
                    self.candidates.pop(next(iter(self.candidates)))  # the oldest stranger
                peer = self.candidates[addr] = Peer(self, addr)
            if peer.last_rx != float("inf"):
                peer.last_rx = time.monotonic()
            got.append((peer, data))
        return got

    def admit(self, peer: Peer) -> None:
        """A candidate that sent a valid message becomes a peer; past MAX_PEERS the quietest one goes."""
        if self.candidates.pop(peer.address, None) is None:
            return  # a peer already (or the fixed remote)
        admitted = [a for a, p in self.peers.items() if p.last_rx != float("inf")]
        if len(admitted) >= MAX_PEERS:
            del self.peers[min(admitted, key=lambda a: self.peers[a].last_rx)]
            self.evicted += 1
        self.peers[peer.address] = peer

    def send(self, buf: bytes, exclude: Peer | None = None) -> None:
        now = time.monotonic()
        for addr, peer in list(self.peers.items()):
            if peer is exclude:
                continue
            if now - peer.last_rx > PEER_TIMEOUT_S:
                del self.peers[addr]
                continue
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                pass  # full buffer or unreachable: UDP drops, the vehicle flies on

    def close(self) -> None:
        self.sock.close()


class TcpServer:
    def __init__(
        self, name: str, bind: tuple[str, int], on_drop: Callable[[socket.socket], None] | None = None
    ) -> None:
        self.name = name
        self.on_drop = (
            on_drop  # told before a connection is closed (the endpoint unregisters it from its selector)
        )
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.peers: dict[socket.socket, Peer] = {}
        self.refused = 0

    def admit(self, peer: Peer) -> None:
        """TCP clients are peers from their connection on (the cap is at accept)."""

    def accept(self) -> list[socket.socket]:
        """Accept every pending connection; returns the new ones."""
        new = []
        while True:
            try:
                conn, addr = self.sock.accept()
            except (BlockingIOError, OSError):
                return new
            if len(self.peers) >= MAX_TCP_CLIENTS:
                conn.close()  # full: the newcomer is refused, the connected clients keep their link
                self.refused += 1
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.peers[conn] = Peer(self, addr, sock=conn)
            new.append(conn)

    def receive(self, conn: socket.socket) -> list[tuple[Peer, bytes]]:
        peer = self.peers.get(conn)
        if peer is None:
            return []
        try:
            data = conn.recv(65535)
        except BlockingIOError:
            return []
        except OSError:
            data = b""
        if not data:
            self.drop(conn)
            return []
        peer.last_rx = time.monotonic()
        return [(peer, data)]

    def send(self, buf: bytes, exclude: Peer | None = None) -> None:
        for conn, peer in list(self.peers.items()):
            if peer is exclude:
                continue
            if len(peer.out) + len(buf) > TCP_OUT_LIMIT:
                continue  # a reader that stopped reading: drop, never block or grow
            peer.out += buf
            self.flush(conn)

    def flush(self, conn: socket.socket) -> None:
        peer = self.peers.get(conn)
        if peer is None or not peer.out:
            return
        try:
            sent = conn.send(peer.out)
            del peer.out[:sent]
        except BlockingIOError:
            pass
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                self.drop(conn)

    def drop(self, conn: socket.socket) -> None:
        if self.peers.pop(conn, None) is not None and self.on_drop is not None:
            self.on_drop(conn)
        try:
            conn.close()
        except OSError:
            pass

    def close(self) -> None:
        for conn in list(self.peers):
            self.drop(conn)
        self.sock.close()
