"""The live agent takes only frames it can track: documented encodings converted to BGR, sizes bounded,
the rest dropped and counted; its reported state never claims tracking on stale frames or a dead link."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from skytrack.agent.live import MAX_SIDE, LiveAgent, to_bgr
from skytrack.ground import wire


class _Bytes:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Source:
    """What zenoh.SourceInfo carries: the publisher's global id (session id, entity id) and a number."""

    def __init__(self, zid: str, eid: int, sn: int) -> None:
        self.source_id = type("EntityGlobalId", (), {"zid": zid, "eid": eid})()
        self.source_sn = sn


class _Sample:
    def __init__(
        self, image: np.ndarray, encoding: wire.Encoding, width=None, height=None, seq=1, source=None
    ) -> None:
        h, w = image.shape[:2]
        nan = float("nan")
        size = (width or w, height or h)
        lens = (100.0, 100.0, w / 2, h / 2)
        header = wire.FrameHeader(seq, 0, 0, *size, encoding, *lens, (nan,) * 3, (1.0, 0, 0, 0), nan, nan)
        self.payload, self.attachment = _Bytes(image.tobytes()), _Bytes(header.pack())
        self.source_info = None if source is None else _Source(*source, seq)


def _agent() -> LiveAgent:
    agent = object.__new__(LiveAgent)  # the frame path only: no Zenoh session, no autopilot link
    agent._frame_lock, agent._frame, agent._frame_rx = threading.Lock(), None, 0.0
    agent.frames_received, agent.frames_dropped, agent._drop_logged = 0, 0, {}
    agent.state = "idle"
    agent._source, agent._source_seq, agent._source_rx = None, -1, 0.0
    return agent


@pytest.mark.parametrize("encoding", [wire.Encoding.BGR8, wire.Encoding.RGB8, wire.Encoding.MONO8])
def test_every_documented_encoding_reaches_the_tracker_as_bgr(encoding):
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :, 0] = 200  # red in RGB
    image = {wire.Encoding.BGR8: rgb[:, :, ::-1].copy(), wire.Encoding.RGB8: rgb,
             wire.Encoding.MONO8: np.full((48, 64), 90, np.uint8)}[encoding]  # fmt: skip
    agent = _agent()
    agent._on_frame(_Sample(image, encoding))
    header, bgr = agent._frame
    assert bgr.shape == (48, 64, 3) and bgr.dtype == np.uint8 and agent.frames_dropped == 0
    if encoding is wire.Encoding.MONO8:
        assert (bgr == 90).all()
    else:
        assert (bgr[:, :, 2] == 200).all() and (bgr[:, :, 0] == 0).all()  # red is red in BGR


def test_frames_it_cannot_track_are_dropped_and_counted(caplog):
    agent = _agent()
    agent._on_frame(_Sample(np.zeros((0, 0, 3), np.uint8), wire.Encoding.BGR8))  # 0x0
    agent._on_frame(_Sample(np.zeros((8, MAX_SIDE + 8, 1), np.uint8), wire.Encoding.MONO8))  # too wide
    agent._on_frame(_Sample(np.zeros((40, 40, 3), np.uint8), wire.Encoding.BGR8, width=41))  # a lying header
    for _ in range(50):
        agent._on_frame(_Sample(np.zeros((0, 0, 3), np.uint8), wire.Encoding.BGR8))
    assert agent._frame is None and agent.frames_dropped == 53
    assert len([r for r in caplog.records if "dropping frames" in r.message]) <= 3  # said once per reason
    assert to_bgr(np.zeros((4, 4), np.uint8), wire.Encoding.MONO8).shape == (4, 4, 3)


def test_the_reported_state_never_claims_tracking_on_stale_frames_or_a_dead_link():
    import time

    agent = _agent()
    agent.state = "tracking"
    now = time.monotonic()
    agent._frame_rx = now
    assert agent.reported_state(now, link_ok=True) == "tracking"
    assert agent.reported_state(now, link_ok=False) == "stalled: no autopilot link"
    assert agent.reported_state(now + 5.0, link_ok=True) == "stalled: no frames"


def test_frames_come_only_from_the_publisher_it_locked_onto_and_in_order():
    image = np.zeros((48, 64, 3), np.uint8)
    camera, intruder = ("a1b2c3", 7), ("ffee00", 3)
    agent = _agent()
    for seq in (1, 2):
        agent._on_frame(_Sample(image, wire.Encoding.BGR8, seq=seq, source=camera))
    agent._on_frame(_Sample(image, wire.Encoding.BGR8, seq=99, source=intruder))  # another publisher
    agent._on_frame(_Sample(image, wire.Encoding.BGR8, seq=2, source=camera))  # a repeat
    agent._on_frame(_Sample(image, wire.Encoding.BGR8, seq=1, source=camera))  # a step back
    agent._on_frame(_Sample(image, wire.Encoding.BGR8, seq=3))  # no source id at all
    assert agent.frames_received == 2 and agent.frames_dropped == 4
    agent._on_frame(_Sample(image, wire.Encoding.BGR8, seq=3, source=camera))
    assert agent.frames_received == 3
    # the followed camera falls silent (a simulator restarting): after SOURCE_LOCK_S the new one is followed
    from skytrack.agent.live import SOURCE_LOCK_S

    agent._source_rx -= SOURCE_LOCK_S + 0.1
    agent._on_frame(_Sample(image, wire.Encoding.BGR8, seq=0, source=intruder))
    assert agent.frames_received == 4 and agent._source == intruder
