"""`skytrack camera`: a real camera on the simulator's Zenoh keys, for the agent and the viewer.

The source is what OpenCV's VideoCapture opens: a V4L2 device (`/dev/video0` or
its index `0`), a network stream (`rtsp://...`, `http://...`) or a video file.
Frames are published exactly as the simulator publishes them (raw BGR with the
92-byte header, a JPEG twin while anyone watches, camera info once a second),
so `skytrack agent` and `skytrack view` cannot tell the difference. A real
camera has no ground truth and no pose: the header's pose fields are NaN.

A file is played at its own frame rate (or `--rate`), looped if asked; a live
source that stops delivering is reopened once a second until it comes back.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2

from skytrack.ground.zenoh_io import ZenohConfig
from skytrack.sim.camera import Intrinsics
from skytrack.sim.publisher import FramePublisher

log = logging.getLogger("skytrack.camera")
LIVE_PREFIXES = ("rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://")


class CameraSourceError(RuntimeError):
    pass


@dataclass
class CameraSource:
    source: str
    width: int | None = None  # resize to this (keeping the aspect) when given
    fov_deg: float = 80.0  # horizontal field of view of the lens, for the intrinsics in the header
    rate_hz: float | None = None  # file playback rate; default the file's own
    loop: bool = False

    @property
    def is_file(self) -> bool:
        return not (self.is_device or self.source.startswith(LIVE_PREFIXES))

    @property
    def is_device(self) -> bool:
        return self.source.isdigit() or self.source.startswith("/dev/video")

    def open(self) -> cv2.VideoCapture:
        if self.is_file and not Path(self.source).is_file():
            raise CameraSourceError(f"{self.source}: no such video file")
        if self.source.isdigit():
            cap = cv2.VideoCapture(int(self.source), cv2.CAP_V4L2)
        elif self.is_device:
            cap = cv2.VideoCapture(self.source, cv2.CAP_V4L2)
        else:
            cap = cv2.VideoCapture(self.source, cv2.CAP_FFMPEG)
        if not cap.isOpened():
            raise CameraSourceError(
                f"{self.source}: OpenCV cannot open it (not a camera, stream or video it can decode)"
            )
        return cap


def run(
    cam: CameraSource,
    zenoh: ZenohConfig,
    vehicle: str = "vehicle1",
    camera: str = "cam0",
    duration_s: float | None = None,
    stop: threading.Event | None = None,
) -> dict:
    """Publish until the file ends (unless looping), `duration_s` passes, or SIGINT/SIGTERM; returns
    counts."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    cap = cam.open()
    ok, frame = cap.read()
    if not ok:
        raise CameraSourceError(f"{cam.source}: opened, but no frame could be read")
    frame = _resized(frame, cam.width)
    h, w = frame.shape[:2]
    fx = (w / 2) / math.tan(math.radians(cam.fov_deg) / 2)
    file_fps = cap.get(cv2.CAP_PROP_FPS)
    rate = cam.rate_hz or (file_fps if cam.is_file and 0 < file_fps <= 240 else 30.0)
    pub = FramePublisher(zenoh, Intrinsics(w, h, fx, fx, w / 2, h / 2), rate, vehicle, camera)
    log.info("%s: %dx%d at %.1f Hz on %s", cam.source, w, h, rate, vehicle)
    start = time.monotonic()
    published = reopened = 0
    next_due = start
    try:
        while not stop.is_set() and (duration_s is None or time.monotonic() - start < duration_s):
            if frame is not None:
                if frame.shape[:2] != (h, w):
                    frame = cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)
                pub.publish(int((time.monotonic() - start) * 1e6), frame, None, None)
                published += 1
            if cam.is_file:  # pace a file at its rate; a live source paces itself
                next_due += 1.0 / rate
                time.sleep(max(0.0, next_due - time.monotonic()))
            ok, raw = cap.read()
            if ok:
                frame = _resized(raw, cam.width)
                continue
            frame = None
            if cam.is_file:
                if not cam.loop:
                    break
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, raw = cap.read()
                frame = _resized(raw, cam.width) if ok else None
                if frame is None:
                    break
                continue
            log.warning("%s stopped delivering frames; reopening", cam.source)
            cap.release()
            time.sleep(1.0)
            try:
                cap = cam.open()
                reopened += 1
            except CameraSourceError as exc:
                log.warning("%s", exc)
    finally:
        cap.release()
        pub.close()
    elapsed = time.monotonic() - start
    return {
        "source": cam.source,
        "width": w,
        "height": h,
        "rate_hz": rate,
        "frames": published,
        "seconds": elapsed,
        "fps": published / elapsed if elapsed > 0 else 0.0,
        "reopened": reopened,
    }


def _resized(frame, width: int | None):
    if width is None or frame.shape[1] == width:
        return frame
    height = int(round(frame.shape[0] * width / frame.shape[1]))
    return cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
