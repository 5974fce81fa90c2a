"""`skytrack camera` publishes a real video on the simulator's Zenoh keys: tested with a video file."""

from __future__ import annotations

import math
import signal
import subprocess
import sys

import cv2
import numpy as np
import zenoh

from skytrack.ground import wire
from skytrack.ground.zenoh_io import ZenohConfig
from tests.conftest import REPO, free_tcp_port, wait_until


def _video(path, frames: int = 60, size=(320, 240), fps: float = 20.0) -> None:
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    assert out.isOpened()
    for i in range(frames):
        img = np.full((size[1], size[0], 3), 90, np.uint8)
        x = 20 + 4 * i
        cv2.rectangle(img, (x, 100), (x + 30, 130), (30, 30, 220), -1)  # a red box moving right
        out.write(img)
    out.release()


def test_video_file_frames_reach_a_subscriber_with_the_sim_wire_format(tmp_path):
    video = tmp_path / "clip.mp4"
    _video(video)
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skytrack",
            "camera",
            "--source",
            str(video),
            "--loop",
            "--rate",
            "30",
            "--zenoh-listen",
            endpoint,
            "--duration",
            "60",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    frames: list[tuple[wire.FrameHeader, np.ndarray]] = []

    def session_up():
        try:
            return zenoh.open(ZenohConfig(connect=[endpoint]).to_zenoh())
        except zenoh.ZError:
            return None  # the camera source is not listening yet

    session = wait_until(session_up, 30, "the camera source's Zenoh endpoint")
    sub = session.declare_subscriber(
        wire.image_key(),
        lambda s: frames.append(wire.decode_frame(s.payload.to_bytes(), s.attachment.to_bytes())),
    )
    wait_until(lambda: len(frames) > 60, 30, "60 frames from the camera source")
    sub.undeclare()
    session.close()
    proc.send_signal(signal.SIGINT)  # a user's Ctrl-C: it stops cleanly
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    header, image = frames[-1]
    assert image.shape == (240, 320, 3) and header.width == 320 and header.encoding == wire.Encoding.BGR8
    assert header.fx == header.fy and abs(header.fx - 160 / math.tan(math.radians(40))) < 1e-3
    assert math.isnan(header.gimbal_pitch) and all(
        math.isnan(v) for v in header.position
    )  # a real camera: no pose
    seqs = [h.seq for h, _ in frames]
    assert seqs == sorted(seqs)
    # the picture is the video's: the red box is where the clip drew it, and it moves
    xs = []
    for _, img in frames[:20]:
        red = (img[:, :, 2] > 150) & (img[:, :, 0] < 100)
        assert red.sum() > 500
        xs.append(np.nonzero(red)[1].mean())
    assert max(xs) - min(xs) > 20


def test_a_missing_or_undecodable_source_fails_clearly(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "skytrack",
            "camera",
            "--source",
            str(tmp_path / "nope.mp4"),
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_tcp_port()}",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "no such video file" in r.stdout + r.stderr
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video" * 100)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "skytrack",
            "camera",
            "--source",
            str(junk),
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_tcp_port()}",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "cannot" in (r.stdout + r.stderr).lower()
