"""The camera as RTP/H.264 for ground stations (`skytrack sitl --video`): a receiver decodes the stream as
QGroundControl would (here PyAV, through an SDP file), frames of the camera's size arrive at its rate of sim
time, and without the flag nothing is sent."""

from __future__ import annotations

import socket
import threading
import time

import av
import pytest

from skytrack.sim.video import VideoTarget, sdp_for
from tests.conftest import free_udp_port

RATE_HZ = 30.0  # the scenario's camera rate
SIZE = (640, 480)


def _decode(sdp_path, seconds: float, out: list) -> None:
    container = av.open(
        str(sdp_path), format="sdp", options={"protocol_whitelist": "file,udp,rtp"}, timeout=15
    )
    end = time.monotonic() + seconds
    try:
        for frame in container.decode(video=0):
            out.append((time.monotonic(), frame.width, frame.height))
            if time.monotonic() > end:
                break
    finally:
        container.close()


def _sim_ms(client) -> int:
    """The vehicle's clock now (what queued up while nobody read is read away first)."""
    client.drain()
    return client.recv("ATTITUDE", 5).time_boot_ms


def test_video_streams_h264_over_rtp_at_the_camera_rate(sitl_process, client_for, tmp_path):
    port = free_udp_port()
    target = VideoTarget("127.0.0.1", port)
    sdp = tmp_path / "camera.sdp"
    sdp.write_text(sdp_for(target))
    frames: list = []
    receiver = threading.Thread(target=_decode, args=(sdp, 12.0, frames), daemon=True)
    receiver.start()  # bound to the port before the stream starts
    sitl = sitl_process(speed=1.0, args=["--video", "--video-target", f"127.0.0.1:{port}"])
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    deadline = time.monotonic() + 60
    while not frames and time.monotonic() < deadline:
        time.sleep(0.1)
    assert frames, f"no video frame decoded; SITL log: {sitl.log.read_text()[-1500:]}"
    # count what arrives over a stretch of the vehicle's clock (the SITL keeps its own pace under load)
    n0, t0 = len(frames), _sim_ms(gcs)
    time.sleep(5.0)
    n1, t1 = len(frames), _sim_ms(gcs)
    receiver.join(20)
    expected = (t1 - t0) / 1000 * RATE_HZ
    assert (n1 - n0) >= 0.85 * expected, (n1 - n0, expected)
    assert {(w, h) for _, w, h in frames} == {SIZE}


def test_no_video_without_the_flag(sitl_process, client_for):
    port = free_udp_port()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", port))
    sink.settimeout(0.5)
    try:
        sitl = sitl_process(speed=1.0, args=["--video-target", f"127.0.0.1:{port}"])
        gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
        gcs.wait_ready()
        t0 = _sim_ms(gcs)
        while _sim_ms(gcs) - t0 < 3000:  # three seconds of camera frames, none on the video port
            with pytest.raises(socket.timeout):
                sink.recvfrom(2048)
    finally:
        sink.close()
