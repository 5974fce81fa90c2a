"""MAVLink 2 message signing, the parts every process shares: the key file and the signing clock.

A key file holds the 32-byte secret as 64 hexadecimal characters (whitespace
around it ignored), as MAVProxy's `signing setup` and ArduPilot take it; it is
written with mode 0600. The signing timestamp counts 10 µs since 2015-01-01
00:00 GMT (the MAVLink signing spec). The signature itself is the spec's: the
first 6 bytes of SHA-256(key + frame up to and including link id and
timestamp).
"""

from __future__ import annotations

import hashlib
import os
import secrets
import struct
import time
from pathlib import Path

KEY_BYTES = 32
SIGNATURE_BLOCK = 13  # link id (1), timestamp (6), signature (6)
INCOMPAT_SIGNED = 0x01
EPOCH_2015 = 1420070400  # 2015-01-01 00:00:00 GMT, in Unix seconds


class KeyFileError(ValueError):
    """A key file that cannot be used, with the file and the reason in its message."""


def load_key(path: Path) -> bytes:
    """The 32-byte key a key file holds; KeyFileError names the file and what is wrong with it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise KeyFileError(f"signing key file {path} does not exist (make one: skytrack signing-key {path})")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"signing key file {path} cannot be read: {exc}") from None
    if len(text) != 2 * KEY_BYTES:
        raise KeyFileError(
            f"signing key file {path}: expected {2 * KEY_BYTES} hexadecimal characters, found {len(text)}"
        )
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(f"signing key file {path}: not hexadecimal") from None


def write_key(path: Path, key: bytes) -> None:
    """Write `key` to `path` as hex, mode 0600, replaced atomically and fsynced (file and folder)."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key has {KEY_BYTES} bytes, not {len(key)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, (key.hex() + "\n").encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def now_timestamp(unix_s: float | None = None) -> int:
    """The signing clock: 10 µs units since 2015-01-01 GMT."""
    unix_s = time.time() if unix_s is None else unix_s
    return max(0, int((unix_s - EPOCH_2015) * 100_000))


def signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of a frame whose bytes up to the signature are `signed_part`."""
    return hashlib.sha256(key + signed_part).digest()[:6]


def signature_fields(frame: bytes) -> tuple[int, int, bytes]:
    """(link id, timestamp, signature) of a signed MAVLink 2 frame."""
    block = frame[-SIGNATURE_BLOCK:]
    (low, high) = struct.unpack("<IH", block[1:7])
    return block[0], low | (high << 32), block[7:]


def is_signed(frame: bytes) -> bool:
    return len(frame) > 10 + SIGNATURE_BLOCK and frame[0] == 0xFD and bool(frame[2] & INCOMPAT_SIGNED)
