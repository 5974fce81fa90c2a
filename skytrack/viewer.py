"""`skytrack view`: the live camera in a browser, with truth and the agent's track drawn on top.

Subscribes to the JPEG twin, the ground truth and the agent's track on Zenoh,
draws the boxes and serves the result as MJPEG over HTTP (`/` is a page that
shows it, `/stream.mjpg` the stream, `/stats` a JSON summary). With
`--record FILE.mp4` it also writes the annotated frames to a video.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from collections import OrderedDict
from http import HTTPStatus
from pathlib import Path

import cv2
import numpy as np

from skytrack.ground import wire
from skytrack.ground.zenoh_io import ZenohConfig, open_session

PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>skytrack view</title>
<style>body{{background:#111;color:#ddd;font-family:sans-serif;margin:1em}}
img{{border:1px solid #444}}</style>
</head><body>
<h3>skytrack &mdash; <span id="key">{key}</span></h3>
<img id="live" src="/stream.mjpg" width="{w}" height="{h}" alt="live camera">
<p>frames received: <span id="frames">0</span> &middot; sim time: <span id="time">-</span> s</p>
<script>
async function poll() {{
  try {{
    const s = await (await fetch('/stats')).json();
    document.getElementById('frames').textContent = s.frames_received;
    document.getElementById('time').textContent = (s.last_time_us / 1e6).toFixed(1);
  }} catch (e) {{}}
  setTimeout(poll, 250);
}}
poll();
</script></body></html>
"""

TRUTH_COLOUR = (0, 255, 0)
TRACK_COLOUR = (0, 200, 255)
TRACK_MAX_AGE_S = (
    1.0  # sim seconds between a frame and the agent's last track message before the box is dropped
)


def track_age_s(header: wire.FrameHeader, track: dict | None) -> float | None:
    """How far the agent's last track message is from this frame, in sim seconds (None: never heard from
    it)."""
    if not track or not isinstance(track.get("time_us"), (int, float)):
        return None
    return abs(header.time_us - track["time_us"]) / 1e6


def annotate(
    image: np.ndarray, header: wire.FrameHeader, truth: dict | None, track: dict | None
) -> np.ndarray:
    """Draw truth boxes (green, with id and visible fraction), the agent's box (orange) while its track is
    fresh
    (TRACK_MAX_AGE_S), and the agent's state in the corner."""
    out = image.copy()
    age = track_age_s(header, track)
    fresh = age is not None and age <= TRACK_MAX_AGE_S
    if age is None:
        state = "agent: not heard from"
    elif fresh:
        state = f"agent: {track.get('action', '?')}"
    else:
        state = f"agent: silent for {age:.0f} s"
    cv2.putText(out, state, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, TRACK_COLOUR, 1, cv2.LINE_AA)
    if truth:
        for t in truth.get("targets", []):
            if t.get("box"):
                x, y, w, h = (int(round(v)) for v in t["box"])
                cv2.rectangle(out, (x, y), (x + w, y + h), TRUTH_COLOUR, 1)
                cv2.putText(
                    out,
                    f"{t['id']} {t['visible_fraction']:.0%}",
                    (x, max(10, y - 3)),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.4,
                    TRUTH_COLOUR,
                    1,
                    cv2.LINE_AA,
                )
    if fresh and track.get("box"):
        x, y, w, h = (int(round(v)) for v in track["box"])
        cv2.rectangle(out, (x, y), (x + w, y + h), TRACK_COLOUR, 2)
        label = f"agent {track.get('confidence', 0):.2f} {track.get('action', '')}"
        cv2.putText(out, label, (x, y + h + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, TRACK_COLOUR, 1, cv2.LINE_AA)
    cv2.putText(
        out,
        f"t={header.time_us / 1e6:7.2f}s #{header.seq}",
        (6, out.shape[0] - 8),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return out


class Viewer:
    """Zenoh in, annotated JPEG frames out (to HTTP clients and an optional MP4)."""

    def __init__(
        self,
        zenoh: ZenohConfig,
        vehicle: str = "vehicle1",
        camera: str = "cam0",
        record: Path | None = None,
        record_fps: float = 30.0,
    ) -> None:
        self.key = wire.jpeg_key(vehicle, camera)
        self._cond = threading.Condition()
        self.jpeg: bytes | None = None
        self.frame_id = 0
        self.frames_received = 0
        self.frames_served = 0
        self.bad_frames = 0
        self.last_time_us = 0
        self.size = (640, 480)
        self._truths: OrderedDict[int, dict] = OrderedDict()  # by frame seq, the last few
        self._track: dict | None = None
        self._record_path = record
        self._record_fps = record_fps
        self._writer: cv2.VideoWriter | None = None
        self._writer_lock = threading.Lock()  # Zenoh's callback threads write; close() releases
        self._closed = False
        self.frames_recorded = 0
        self.session = open_session(zenoh)
        self._subs = [
            self.session.declare_subscriber(self.key, self._on_frame),
            self.session.declare_subscriber(wire.truth_key(vehicle), self._on_truth),
            self.session.declare_subscriber(wire.track_key(vehicle), self._on_track),
        ]

    def _on_truth(self, sample) -> None:
        try:
            truth = json.loads(sample.payload.to_bytes())
            self._truths[int(truth["seq"])] = truth
        except (ValueError, KeyError, TypeError):
            return
        while len(self._truths) > 16:
            self._truths.popitem(last=False)

    def _on_track(self, sample) -> None:
        try:
            self._track = json.loads(sample.payload.to_bytes())
        except ValueError:
            pass

    def _on_frame(self, sample) -> None:
        try:
            if sample.attachment is None:
                raise wire.WireError("frame without header attachment")
            header = wire.FrameHeader.unpack(sample.attachment.to_bytes())
            image = cv2.imdecode(np.frombuffer(sample.payload.to_bytes(), np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise wire.WireError(f"frame {header.seq}: JPEG did not decode")
        except wire.WireError:
            self.bad_frames += 1
            return
        truth = self._truths.get(header.seq) or (
            next(reversed(self._truths.values())) if self._truths else None
        )
        out = annotate(image, header, truth, self._track)
        ok, jpg = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if not ok:
            return
        if self._record_path is not None:
            self._record(out)
        with self._cond:
            self.jpeg = jpg.tobytes()
            self.frame_id += 1
            self.frames_received += 1
            self.last_time_us = header.time_us
            self.size = (header.width, header.height)
            self._cond.notify_all()

    def _record(self, frame: np.ndarray) -> None:
        with self._writer_lock:
            if not self._closed:
                self._record_locked(frame)

    def _record_locked(self, frame: np.ndarray) -> None:
        if self._writer is None:
            self._record_path.parent.mkdir(parents=True, exist_ok=True)
            h, w = frame.shape[:2]
            self._writer = cv2.VideoWriter(
                str(self._record_path), cv2.VideoWriter_fourcc(*"mp4v"), self._record_fps, (w, h)
            )
            if not self._writer.isOpened():
                raise RuntimeError(f"cannot write video {self._record_path}")
        self._writer.write(frame)
        self.frames_recorded += 1

    def next_jpeg(self, after: int, timeout: float = 2.0) -> tuple[int, bytes | None]:
        with self._cond:
            self._cond.wait_for(lambda: self.frame_id > after, timeout)
            return self.frame_id, self.jpeg

    def stats(self) -> dict:
        return {
            "key": self.key,
            "frames_received": self.frames_received,
            "frames_served": self.frames_served,
            "bad_frames": self.bad_frames,
            "last_time_us": self.last_time_us,
            "frames_recorded": self.frames_recorded,
        }

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
        with self._writer_lock:  # a frame still in a callback must neither write into a released writer nor
            self._closed = True  # open a new one over the finished video
            if self._writer is not None:
                self._writer.release()
                self._writer = None


MAX_STREAMS = 8  # MJPEG clients at once; more are answered 503, the others keep their stream
KEEPALIVE_S = 5.0
STREAM_POLL_S = 1 / 60


def make_app(viewer: Viewer):
    """The viewer's HTTP side on aiohttp: one event loop, no thread per connection; an unfinished request
    costs a coroutine, not a thread, and idle connections close after KEEPALIVE_S."""
    import asyncio

    from aiohttp import web

    streams = 0

    async def index(request: web.Request) -> web.Response:
        w, h = viewer.size
        body = PAGE.format(key=viewer.key, w=w, h=h)
        return web.Response(text=body, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def stats(request: web.Request) -> web.Response:
        return web.json_response(viewer.stats(), headers={"Cache-Control": "no-store"})

    async def frame(request: web.Request) -> web.Response:
        _, jpg = viewer.next_jpeg(-1, 0.0)
        if jpg is None:
            return web.Response(status=HTTPStatus.SERVICE_UNAVAILABLE, text="no frame yet\n")
        return web.Response(body=jpg, content_type="image/jpeg", headers={"Cache-Control": "no-store"})

    async def stream(request: web.Request) -> web.StreamResponse:
        nonlocal streams
        if streams >= MAX_STREAMS:
            return web.Response(status=HTTPStatus.SERVICE_UNAVAILABLE, text="too many viewers\n")
        streams += 1
        try:
            response = web.StreamResponse(
                headers={
                    "Content-Type": "multipart/x-mixed-replace; boundary=frame",
                    "Cache-Control": "no-store",
                }
            )
            await response.prepare(request)
            last = -1
            while True:
                if viewer.frame_id == last:
                    await asyncio.sleep(STREAM_POLL_S)
                    continue
                last, jpg = viewer.next_jpeg(last, 0.0)
                if jpg is None:
                    continue
                head = b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: " + str(len(jpg)).encode()
                await response.write(head + b"\r\n\r\n" + jpg + b"\r\n")
                viewer.frames_served += 1
        except (ConnectionResetError, asyncio.CancelledError):
            return response
        finally:
            streams -= 1

    app = web.Application()
    app.router.add_get("/", index)
    app.router.add_get("/stats", stats)
    app.router.add_get("/frame.jpg", frame)
    app.router.add_get("/stream.mjpg", stream)
    return app


class HttpServer:
    """The aiohttp app on its own event loop in a thread; shutdown() stops it."""

    def __init__(self, viewer: Viewer, host: str, port: int) -> None:
        import asyncio

        from aiohttp import web

        self._loop = asyncio.new_event_loop()
        self._runner = web.AppRunner(
            make_app(viewer), access_log=None, keepalive_timeout=KEEPALIVE_S, handler_cancellation=True
        )
        self._loop.run_until_complete(self._runner.setup())
        site = web.TCPSite(self._runner, host, port, backlog=64)
        self._loop.run_until_complete(site.start())  # a port in use raises here, in the caller
        self._thread = threading.Thread(target=self._loop.run_forever, name="viewer-http", daemon=True)
        self._thread.start()

    def shutdown(self) -> None:
        import asyncio

        if not self._loop.is_running():
            return
        asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop).result(timeout=10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)


def serve(viewer: Viewer, host: str, port: int) -> HttpServer:
    return HttpServer(viewer, host, port)


def run(
    zenoh: ZenohConfig, host: str, port: int, vehicle: str, record: Path | None, duration: float | None
) -> dict:
    viewer = Viewer(zenoh, vehicle, record=record)
    server = serve(viewer, host, port)
    start = time.monotonic()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        while not stop.is_set() and (duration is None or time.monotonic() - start < duration):
            stop.wait(0.2)
    finally:
        server.shutdown()
        viewer.close()
    return viewer.stats()
