"""The gimbal camera as RTP/H.264 over UDP, as PX4's Gazebo SITL streams it to QGroundControl (UDP 5600,
dynamic payload type 96): `skytrack sitl --video`, off by default.

Encoding runs on its own thread through PyAV (FFmpeg's libx264, ultrafast and zero-latency, an IDR frame
every second so that a ground station joining late starts within one): the simulation hands each rendered
frame over and never waits; when the encoder falls behind, the older frame is dropped (counted), never the
simulation's time. PyAV comes with the `video` extra (`pip install 'skytrack[video]'`)."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np

log = logging.getLogger("skytrack.video")
DEFAULT_TARGET = "127.0.0.1:5600"


class VideoUnavailable(RuntimeError):
    """PyAV (or its H.264 encoder) is missing: the video cannot start."""


@dataclass(frozen=True, slots=True)
class VideoTarget:
    host: str
    port: int

    @classmethod
    def parse(cls, text: str) -> VideoTarget:
        host, _, port = text.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"video target {text!r} is not HOST:PORT")
        return cls(host, int(port))

    @property
    def url(self) -> str:
        return f"rtp://{self.host}:{self.port}"


def sdp_for(target: VideoTarget, payload_type: int = 96) -> str:
    """The SDP a receiver (ffplay, VLC, PyAV) opens to decode the stream; QGroundControl needs none."""
    return (
        "v=0\no=- 0 0 IN IP4 127.0.0.1\ns=skytrack camera\n"
        f"c=IN IP4 {target.host}\nt=0 0\nm=video {target.port} RTP/AVP {payload_type}\n"
        f"a=rtpmap:{payload_type} H264/90000\na=fmtp:{payload_type} packetization-mode=1\n"
    )


class VideoStreamer:
    """Frames in (BGR, any size fixed at the first), RTP/H.264 out to `target`, at `rate_hz`."""

    def __init__(self, target: VideoTarget, rate_hz: float) -> None:
        try:
            import av
        except ImportError as exc:
            raise VideoUnavailable("the video needs PyAV: pip install 'skytrack[video]'") from exc
        try:
            av.codec.Codec("libx264", "w")
        except Exception as exc:  # this FFmpeg build has no H.264 encoder
            raise VideoUnavailable(f"no H.264 encoder in PyAV's FFmpeg: {exc}") from exc
        self._av = av
        self.target = target
        self.rate_hz = rate_hz
        self.sent = 0
        self.dropped = 0
        self._pending: np.ndarray | None = None
        self._cv = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="video", daemon=True)
        self._thread.start()

    def push(self, image: np.ndarray) -> None:
        """Hand a frame over; returns at once (an unsent older frame is replaced)."""
        with self._cv:
            if self._pending is not None:
                self.dropped += 1
            self._pending = image
            self._cv.notify()

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        av = self._av
        container = stream = None
        index = 0
        try:
            while True:
                with self._cv:
                    while self._pending is None and not self._stop:
                        self._cv.wait()
                    if self._stop:
                        break
                    image, self._pending = self._pending, None
                if container is None:
                    container = av.open(self.target.url, mode="w", format="rtp")
                    stream = container.add_stream("libx264", rate=round(self.rate_hz))
                    stream.width, stream.height = image.shape[1] // 2 * 2, image.shape[0] // 2 * 2
                    stream.pix_fmt = "yuv420p"
                    gop = max(1, round(self.rate_hz))
                    stream.options = {"preset": "ultrafast", "tune": "zerolatency", "g": str(gop),
                                      "x264-params": f"keyint={gop}:repeat-headers=1"}  # fmt: skip
                    log.info("video: RTP/H.264 to %s at %g Hz", self.target.url, self.rate_hz)
                frame = av.VideoFrame.from_ndarray(image[: stream.height, : stream.width], format="bgr24")
                frame.pts = index
                index += 1
                for packet in stream.encode(frame):
                    container.mux(packet)
                self.sent += 1
        except Exception:  # the video must never take the simulation down
            log.exception("video stopped")
        finally:
            if container is not None:
                try:
                    for packet in stream.encode(None):
                        container.mux(packet)
                    container.close()
                except Exception:
                    pass
