"""The MAVLink log protocol, as PX4's mavlink_log_handler serves it: LOG_REQUEST_LIST answered with one
LOG_ENTRY per flight log (or one empty entry when there is none), LOG_REQUEST_DATA with LOG_DATA chunks of
90 bytes, LOG_REQUEST_END to stop. The logs here are the SITL's .tlog files in its run directory, the newest
(still being written) last.

A transfer goes out a few chunks per service tick, so that a download never starves the telemetry."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger("skytrack.mavlink")
CHUNK = 90  # LOG_DATA.data
CHUNKS_PER_TICK = 16
ALL = 0xFFFFFFFF


@dataclass
class _Transfer:
    path: Path
    log_id: int
    offset: int
    end: int  # one past the last byte asked for


class LogProtocol:
    """Mixed into MavlinkEndpoint, which provides `mav`, `send` and `tlog` (its writer, or None)."""

    mav: mavlink.MAVLink

    def _init_logs(self, run_dir: Path | None) -> None:
        self._log_dir = run_dir
        self._transfer: _Transfer | None = None

    def _logs(self) -> list[Path]:
        if self._log_dir is None or not self._log_dir.is_dir():
            return []
        return sorted(self._log_dir.glob("*.tlog"), key=lambda p: (p.stat().st_mtime, p.name))

    def _on_log_request_list(self, msg: mavlink.MAVLink_message) -> None:
        if self.tlog is not None:
            self.tlog.flush()  # the newest log's size as it stands
        logs = self._logs()
        if not logs:
            self.send(self.mav.log_entry_encode(0, 0, 0, 0, 0))  # PX4's answer to an empty list
            return
        last = len(logs) - 1
        first, final = max(0, msg.start), min(msg.end, last)
        for i in range(first, final + 1):
            st = logs[i].stat()
            self.send(self.mav.log_entry_encode(i, len(logs), last, int(st.st_mtime), st.st_size))

    def _on_log_request_data(self, msg: mavlink.MAVLink_message) -> None:
        logs = self._logs()
        if not 0 <= msg.id < len(logs):
            # PX4 answers a log it does not have with one empty LOG_DATA at the asked offset
            self.send(self.mav.log_data_encode(msg.id, msg.ofs, 0, [0] * CHUNK))
            return
        path = logs[msg.id]
        if self.tlog is not None and self.tlog.path == path:
            self.tlog.flush()
        size = path.stat().st_size
        end = size if msg.count == ALL else min(size, msg.ofs + msg.count)
        self._transfer = _Transfer(path, msg.id, min(msg.ofs, size), end)

    def _on_log_request_end(self, msg: mavlink.MAVLink_message) -> None:
        self._transfer = None

    def _on_log_erase(self, msg: mavlink.MAVLink_message) -> None:
        # PX4 deletes its logs; the .tlogs are the user's flight records, kept in their run directory
        log.warning("LOG_ERASE ignored: the flight logs stay in %s", self._log_dir)

    def _send_log_chunks(self) -> None:
        t = self._transfer
        if t is None:
            return
        try:
            with open(t.path, "rb") as f:
                f.seek(t.offset)
                for _ in range(CHUNKS_PER_TICK):
                    data = f.read(min(CHUNK, t.end - t.offset)) if t.offset < t.end else b""
                    self.send(
                        self.mav.log_data_encode(
                            t.log_id, t.offset, len(data), list(data.ljust(CHUNK, b"\0"))
                        )
                    )
                    t.offset += len(data)
                    if len(data) < CHUNK:  # the last (short or empty) chunk ends the transfer
                        self._transfer = None
                        return
        except OSError as exc:
            log.error("log %d: %s; transfer stopped", t.log_id, exc)
            self._transfer = None
