"""The MAVLink FTP server (FILE_TRANSFER_PROTOCOL), as PX4's mavlink_ftp serves it, read-only.

What it serves:
- `/log/`: the SITL's flight logs (.tlog), newest last, the one being written at its size when opened;
- `@PARAM/param.pck`: every parameter in the packed form MAVProxy and ArduPilot's ground stations fetch
  instead of PARAM_REQUEST_LIST (`?withdefaults=1` adds each default that differs);
- `/etc/extras/`: the component metadata COMPONENT_METADATA points at (`component_metadata.py`), as PX4.

Operations: ListDirectory, OpenFileRO, ReadFile, BurstReadFile, CalcFileCRC32, TerminateSession,
ResetSessions. Writes (create, write, remove, rename, truncate, mkdir, rmdir, open for writing) get NAK
FileProtected; an unknown opcode NAK UnknownCommand; a path outside what is served NAK FileNotFound;
a read past the end NAK EOF; a session not open NAK InvalidSession; more than MAX_SESSIONS open NAK
NoSessionsAvailable. Never silence."""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from skytrack.service import component_metadata
from skytrack.service.params import PARAMS, ParamStore, ParamType

M = mavlink
HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, pad, offset
DATA_MAX = 239
MAX_SESSIONS = 4
BURST_PACKETS = 32  # chunks a BurstReadFile answers before burst_complete (the client asks for more)

OP_TERMINATE, OP_RESET, OP_LIST, OP_OPEN_RO, OP_READ = 1, 2, 3, 4, 5
OP_CREATE, OP_WRITE, OP_REMOVE, OP_MKDIR, OP_RMDIR, OP_OPEN_WO, OP_TRUNCATE, OP_RENAME = (
    6,
    7,
    8,
    9,
    10,
    11,
    12,
    13,
)
OP_CRC32, OP_BURST = 14, 15
OP_ACK, OP_NAK = 128, 129
WRITES = {OP_CREATE, OP_WRITE, OP_REMOVE, OP_MKDIR, OP_RMDIR, OP_OPEN_WO, OP_TRUNCATE, OP_RENAME}
ERR_FAIL, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION, ERR_NO_SESSIONS, ERR_EOF = 1, 3, 4, 5, 6
ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 7, 9, 10

PARAM_PATH = "@PARAM/param.pck"
PCK_MAGIC, PCK_MAGIC_DEFAULTS = 0x671B, 0x671C
PCK_INT32, PCK_FLOAT = 3, 4


def param_pck(params: ParamStore, with_defaults: bool) -> bytes:
    """The parameters packed as ArduPilot's @PARAM/param.pck (MAVProxy's param_ftp decodes it): a header
    (magic, count, total), then per parameter a type byte (default flag in bit 4), a byte with the name's
    new length - 1 and the length it shares with the previous name, the new characters, the value and,
    with defaults, the default."""
    out = bytearray(
        struct.pack("<HHH", PCK_MAGIC_DEFAULTS if with_defaults else PCK_MAGIC, len(PARAMS), len(PARAMS))
    )
    last = b""
    for spec in sorted(PARAMS, key=lambda s: s.name):
        name = spec.name.encode()
        common = 0
        while common < min(len(last), len(name) - 1, 15) and last[common] == name[common]:
            common += 1
        ptype, fmt = (PCK_INT32, "<i") if spec.type is ParamType.INT32 else (PCK_FLOAT, "<f")
        value = params[spec.name]
        has_default = with_defaults and value != spec.default
        out += bytes([ptype | (0x10 if has_default else 0), (len(name) - common - 1) << 4 | common])
        out += name[common:]
        cast = int if spec.type is ParamType.INT32 else float
        out += struct.pack(fmt, cast(value))
        if has_default:
            out += struct.pack(fmt, cast(spec.default))
        last = name
    return bytes(out)


@dataclass
class _Session:
    data: bytes


class FtpProtocol:
    """Mixed into MavlinkEndpoint, which provides `mav`, `send`, `autopilot` (its parameters) and `_logs()`
    (the flight logs, from the log protocol)."""

    mav: mavlink.MAVLink

    def _init_ftp(self) -> None:
        self._sessions: dict[int, _Session] = {}

    # ------------------------------------------------------------------ the file system served

    def _ftp_files(self, directory: str) -> list[tuple[str, int | None]] | None:
        """A directory's entries (name, size; None for a directory), or None if it is not served."""
        d = directory.strip("/")
        if d == "":
            return [("log", None), ("@PARAM", None), ("etc", None)]
        if d == "etc":
            return [("extras", None)]
        if d == component_metadata.EXTRAS_DIR:
            return [(name, len(data)) for name, data in component_metadata.files().items()]
        if d == "log":
            if self.tlog is not None:
                self.tlog.flush()  # the log being written, at its size now
            return [(p.name, p.stat().st_size) for p in self._logs()]
        if d == "@PARAM":
            return [("param.pck", None)]
        return None

    def _ftp_read_all(self, path: str) -> bytes | None:
        """A served file's content, or None if there is no such file."""
        name, _, query = path.partition("?")
        name = name.lstrip("/") if name.startswith("/@") else name
        if name == PARAM_PATH:
            return param_pck(self.autopilot.params, "withdefaults=1" in query)
        parts = name.strip("/").split("/")
        if "/".join(parts[:-1]) == component_metadata.EXTRAS_DIR:
            return component_metadata.files().get(parts[-1])
        if len(parts) == 2 and parts[0] == "log":
            for p in self._logs():
                if p.name == parts[1]:
                    if self.tlog is not None and self.tlog.path == p:
                        self.tlog.flush()
                    return p.read_bytes()
        return None

    # ------------------------------------------------------------------ the protocol

    def _on_file_transfer_protocol(self, msg: mavlink.MAVLink_message) -> None:
        payload = bytes(msg.payload)
        seq, session, opcode, size, _, _, _, offset = HEADER.unpack(payload[: HEADER.size])
        data = payload[HEADER.size : HEADER.size + min(size, DATA_MAX)]
        reply = _Reply(self, msg, seq, session, opcode)
        if size > DATA_MAX:
            reply.nak(ERR_INVALID_DATA_SIZE)
        elif opcode == OP_LIST:
            self._ftp_list(reply, data.split(b"\0")[0].decode(errors="replace"), offset)
        elif opcode in (OP_OPEN_RO, OP_CRC32):
            self._ftp_open(reply, data.split(b"\0")[0].decode(errors="replace"), crc=opcode == OP_CRC32)
        elif opcode in (OP_READ, OP_BURST):
            self._ftp_read(reply, session, offset, size or DATA_MAX, burst=opcode == OP_BURST)
        elif opcode == OP_TERMINATE:
            if self._sessions.pop(session, None) is None:
                reply.nak(ERR_INVALID_SESSION)
            else:
                reply.ack()
        elif opcode == OP_RESET:
            self._sessions.clear()
            reply.ack()
        elif opcode in WRITES:
            reply.nak(ERR_FILE_PROTECTED)  # the served files are read-only
        else:
            reply.nak(ERR_UNKNOWN_COMMAND)

    def _ftp_list(self, reply: _Reply, directory: str, offset: int) -> None:
        entries = self._ftp_files(directory)
        if entries is None:
            reply.nak(ERR_FILE_NOT_FOUND)
            return
        if offset >= len(entries):
            reply.nak(ERR_EOF)
            return
        out = bytearray()
        for name, size in entries[offset:]:
            entry = (f"D{name}" if size is None else f"F{name}\t{size}").encode() + b"\0"
            if len(out) + len(entry) > DATA_MAX:
                break
            out += entry
        reply.ack(bytes(out), offset=offset)

    def _ftp_open(self, reply: _Reply, path: str, crc: bool) -> None:
        if ".." in path.split("/"):
            reply.nak(ERR_FILE_NOT_FOUND)
            return
        try:
            content = self._ftp_read_all(path)
        except OSError:
            reply.nak(ERR_FAIL)
            return
        if content is None:
            reply.nak(ERR_FILE_NOT_FOUND)
            return
        if crc:
            reply.ack(struct.pack("<I", zlib.crc32(content) & 0xFFFFFFFF))
            return
        # The session is the one the request names, as ArduPilot's server takes it and MAVProxy's parallel
        # transfers expect (a client that always sends 0, as QGroundControl, then uses the 0 it gets back);
        # opening it again (a retried request) replaces it.
        session = reply.session
        if session not in self._sessions and len(self._sessions) >= MAX_SESSIONS:
            reply.nak(ERR_NO_SESSIONS)
            return
        self._sessions[session] = _Session(content)
        reply.session = session
        reply.ack(struct.pack("<I", len(content)))

    def _ftp_read(self, reply: _Reply, session: int, offset: int, size: int, burst: bool) -> None:
        s = self._sessions.get(session)
        if s is None:
            reply.nak(ERR_INVALID_SESSION)
            return
        if offset >= len(s.data):
            reply.nak(ERR_EOF, offset=offset)
            return
        chunk = min(size, DATA_MAX)
        if not burst:
            reply.ack(s.data[offset : offset + chunk], offset=offset)
            return
        for i in range(BURST_PACKETS):
            part = s.data[offset : offset + chunk]
            last = i == BURST_PACKETS - 1 or offset + len(part) >= len(s.data)
            reply.ack(part, offset=offset, burst_complete=last)
            offset += len(part)
            if last:
                return


class _Reply:
    """Answers one request: seq + 1, the request's opcode and session, to the requester."""

    def __init__(
        self, endpoint: FtpProtocol, msg: mavlink.MAVLink_message, seq: int, session: int, opcode: int
    ):
        self.endpoint, self.msg, self.seq, self.session, self.opcode = endpoint, msg, seq, session, opcode

    def _send(self, opcode: int, data: bytes, offset: int, burst_complete: bool) -> None:
        header = HEADER.pack(
            (self.seq + 1) & 0xFFFF,
            self.session,
            opcode,
            len(data),
            self.opcode,
            int(burst_complete),
            0,
            offset,
        )
        payload = (header + data).ljust(251, b"\0")
        ep = self.endpoint
        ep.send(
            ep.mav.file_transfer_protocol_encode(
                0, self.msg.get_srcSystem(), self.msg.get_srcComponent(), list(payload)
            )
        )

    def ack(self, data: bytes = b"", offset: int = 0, burst_complete: bool = False) -> None:
        self._send(OP_ACK, data, offset, burst_complete)

    def nak(self, error: int, offset: int = 0) -> None:
        self._send(OP_NAK, bytes([error]), offset, False)
