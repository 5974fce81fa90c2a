"""Wire formats shared by the SITL, the agent and the viewers: Zenoh keys and payloads.

Key expressions are versioned (`skytrack/v1/...`). Payloads:

| key | payload | attachment |
|---|---|---|
| `skytrack/v1/<vehicle>/camera/<cam>/image` | raw pixels, row-major, `encoding` says the layout |
`FrameHeader` (92 bytes) |
| `skytrack/v1/<vehicle>/camera/<cam>/image/jpeg` | the same frame as JPEG, for viewers | `FrameHeader` |
| `skytrack/v1/<vehicle>/camera/<cam>/info` | JSON `CameraInfo`, once a second | - |
| `skytrack/v1/<vehicle>/truth/targets` | JSON `{"seq", "time_us", "targets": [...]}` per frame (simulation
only) | - |
| `skytrack/v1/<vehicle>/agent/track` | JSON `{"seq", "time_us", "box", "confidence", "action"}` | - |

`FrameHeader` is little-endian: magic `b"STKF"`, version u16, encoding u16,
seq u64, sim time us u64, publish time u64 (wall clock, ns since the Unix
epoch, for latency), width u32, height u32, fx fy cx cy f32, camera
position north east down f32 (m, local NED at home), camera attitude
quaternion w x y z f32 (camera -> NED; camera axes x right, y down, z
forward), gimbal pitch and yaw f32 (rad, earth frame).
"""

from __future__ import annotations

import json
import struct
from dataclasses import asdict, dataclass
from enum import IntEnum

PREFIX = "skytrack/v1"
MAGIC = b"STKF"
VERSION = 1
_HEADER = struct.Struct("<4sHHQQQII4f3f4f2f")
HEADER_SIZE = _HEADER.size


def image_key(vehicle: str = "vehicle1", camera: str = "cam0") -> str:
    return f"{PREFIX}/{vehicle}/camera/{camera}/image"


def jpeg_key(vehicle: str = "vehicle1", camera: str = "cam0") -> str:
    return image_key(vehicle, camera) + "/jpeg"


def info_key(vehicle: str = "vehicle1", camera: str = "cam0") -> str:
    return f"{PREFIX}/{vehicle}/camera/{camera}/info"


def truth_key(vehicle: str = "vehicle1") -> str:
    return f"{PREFIX}/{vehicle}/truth/targets"


def track_key(vehicle: str = "vehicle1") -> str:
    return f"{PREFIX}/{vehicle}/agent/track"


class Encoding(IntEnum):
    BGR8 = 1
    RGB8 = 2
    MONO8 = 3
    JPEG = 4

    @property
    def channels(self) -> int:
        return {Encoding.BGR8: 3, Encoding.RGB8: 3, Encoding.MONO8: 1, Encoding.JPEG: 0}[self]


class WireError(ValueError):
    """A payload that does not follow the wire format; says what was wrong."""


@dataclass(frozen=True, slots=True)
class FrameHeader:
    seq: int
    time_us: int
    publish_ns: int
    width: int
    height: int
    encoding: Encoding
    fx: float
    fy: float
    cx: float
    cy: float
    position: tuple[float, float, float]
    attitude: tuple[float, float, float, float]
    gimbal_pitch: float
    gimbal_yaw: float

    def pack(self) -> bytes:
        return _HEADER.pack(
            MAGIC,
            VERSION,
            int(self.encoding),
            self.seq,
            self.time_us,
            self.publish_ns,
            self.width,
            self.height,
            self.fx,
            self.fy,
            self.cx,
            self.cy,
            *self.position,
            *self.attitude,
            self.gimbal_pitch,
            self.gimbal_yaw,
        )

    @classmethod
    def unpack(cls, data: bytes) -> FrameHeader:
        if len(data) != HEADER_SIZE:
            raise WireError(f"frame header is {len(data)} bytes, expected {HEADER_SIZE}")
        f = _HEADER.unpack(data)
        if f[0] != MAGIC:
            raise WireError(f"frame header magic {f[0]!r}, expected {MAGIC!r}")
        if f[1] != VERSION:
            raise WireError(f"frame header version {f[1]}, this reader knows {VERSION}")
        try:
            encoding = Encoding(f[2])
        except ValueError:
            raise WireError(f"unknown frame encoding {f[2]}") from None
        return cls(
            f[3], f[4], f[5], f[6], f[7], encoding, *f[8:12], tuple(f[12:15]), tuple(f[15:19]), f[19], f[20]
        )

    def payload_size(self) -> int | None:
        c = self.encoding.channels
        return self.width * self.height * c if c else None


@dataclass(frozen=True, slots=True)
class CameraInfo:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rate_hz: float
    encoding: str = "BGR8"

    def to_json(self) -> bytes:
        return json.dumps(asdict(self)).encode()


def decode_frame(payload: bytes, attachment: bytes):
    """(header, image as a numpy array HxWxC) from a raw-image sample; raises WireError."""
    import numpy as np

    header = FrameHeader.unpack(attachment)
    expected = header.payload_size()
    if expected is None:
        raise WireError("decode_frame reads raw frames; use the JPEG key's bytes with cv2.imdecode")
    if len(payload) != expected:
        raise WireError(
            f"frame {header.seq}: {len(payload)} bytes, expected {expected} for "
            f"{header.width}x{header.height} {header.encoding.name}"
        )
    c = header.encoding.channels
    shape = (header.height, header.width, c) if c > 1 else (header.height, header.width)
    return header, np.frombuffer(payload, np.uint8).reshape(shape)
