"""`skytrack probe`: subscribe to a camera on Zenoh and report what arrives.

Checks every header, counts frames, measures the rate in sim and wall time
and the publish-to-receive latency (both ends on one machine share the wall
clock). It can also stall (sleep in its callback) to show that a slow
subscriber does not slow the simulation down. Prints one JSON line.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from skytrack.ground import wire
from skytrack.ground.zenoh_io import ZenohConfig, open_session


def probe(
    zenoh: ZenohConfig,
    seconds: float,
    vehicle: str = "vehicle1",
    stall_s: float = 0.0,
    wait_first_s: float = 20.0,
) -> dict:
    session = open_session(zenoh)
    lock = threading.Lock()
    rows: list[tuple[int, int, int, int]] = []  # seq, sim time, publish ns, receive ns
    errors: list[str] = []
    shape: dict[str, object] = {}
    first = threading.Event()

    def on_frame(sample) -> None:
        now = time.time_ns()
        try:
            header, image = wire.decode_frame(
                sample.payload.to_bytes(), sample.attachment.to_bytes() if sample.attachment else b""
            )
        except wire.WireError as exc:
            errors.append(str(exc))
            return
        with lock:
            rows.append((header.seq, header.time_us, header.publish_ns, now))
            shape.update(
                width=header.width,
                height=header.height,
                fx=header.fx,
                encoding=header.encoding.name,
                mean_pixel=float(image.mean()),
            )
        first.set()
        if stall_s:
            time.sleep(stall_s)

    sub = session.declare_subscriber(wire.image_key(vehicle), on_frame)
    got_first = first.wait(wait_first_s)
    start = time.monotonic()
    if got_first:
        time.sleep(seconds)
    sub.undeclare()
    try:
        session.close()
    except Exception:  # zenoh.ZError "close operation timed out": the figures are already in hand
        pass
    with lock:
        data = list(rows)
    result: dict[str, object] = {
        "frames": len(data),
        "errors": errors[:5],
        **shape,
        "waited_for_first": got_first,
    }
    if len(data) >= 2:
        seqs = [r[0] for r in data]
        sim = [r[1] for r in data]
        lat_ms = np.array([(r[3] - r[2]) / 1e6 for r in data])
        wall_s = (data[-1][3] - data[0][3]) / 1e9
        result.update(
            seq_increasing=all(b > a for a, b in zip(seqs, seqs[1:])),
            sim_time_increasing=all(b > a for a, b in zip(sim, sim[1:])),
            dropped=int(seqs[-1] - seqs[0] + 1 - len(seqs)),
            rate_wall_hz=(len(data) - 1) / wall_s if wall_s > 0 else 0.0,
            rate_sim_hz=(len(data) - 1) / ((sim[-1] - sim[0]) / 1e6) if sim[-1] > sim[0] else 0.0,
            latency_ms_p50=float(np.percentile(lat_ms, 50)),
            latency_ms_p99=float(np.percentile(lat_ms, 99)),
            latency_ms_max=float(lat_ms.max()),
            listened_s=time.monotonic() - start,
        )
    return result


def main_json(**kw) -> str:
    return json.dumps(probe(**kw))
