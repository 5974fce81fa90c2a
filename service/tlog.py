"""The flight log: MAVProxy's .tlog format."""

from __future__ import annotations

import struct
import time
from pathlib import Path


class TlogWriter:
    """MAVProxy's .tlog: each packet prefixed by its big-endian uint64 time in microseconds."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f = open(path, "ab")
        self._last_flush = time.monotonic()

    def write(self, buf: bytes) -> None:
        self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self._f.flush()
            self._last_flush = now

    def flush(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()
