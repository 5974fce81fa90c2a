"""The simulator's ground truth on Zenoh, watched from outside: for demos, tests and benchmarks.

Agents never read it (they see only frames and MAVLink); whoever evaluates them does.
"""

from __future__ import annotations

import json
import math
import threading
import time

import zenoh

from skytrack.ground import wire
from skytrack.ground.zenoh_io import ZenohConfig

IN_VIEW = 0.2  # visible fraction above which the target counts as in view


class TruthWatch:
    """The primary target's box and visibility, logged against wall time."""

    def __init__(self, endpoint: str, vehicle: str = "vehicle1", width: int = 640, height: int = 480) -> None:
        self.width, self.height = width, height
        self.session = zenoh.open(ZenohConfig(connect=[endpoint]).to_zenoh())
        self.latest: dict | None = None
        self.log: list[
            tuple[float, float, float]
        ] = []  # wall time, visible fraction, normalised centre error (NaN: out)
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(wire.truth_key(vehicle), self._on)

    def _on(self, sample) -> None:
        try:
            t = json.loads(sample.payload.to_bytes())["targets"][0]
        except (ValueError, KeyError, IndexError):
            return
        visible = t["visible_fraction"] if t["box"] else 0.0
        error = float("nan")
        if t["box"]:
            x, y, w, h = t["box"]
            error = math.hypot(
                (x + w / 2) / (self.width / 2) - 1, (y + h / 2) / (self.height / 2) - 1
            ) / math.sqrt(2)
        with self._lock:
            self.latest = t
            self.log.append((time.monotonic(), visible, error))

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()

    def wait_box(self, timeout_s: float = 20.0) -> tuple[float, float, float, float]:
        """The target's box once it is in view, normalised (x0, y0, x1, y1): what an operator would draw."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            t = self.latest
            if t is not None and t["box"] and t["visible_fraction"] > 0.5:
                x, y, w, h = t["box"]
                return x / self.width, y / self.height, (x + w) / self.width, (y + h) / self.height
            time.sleep(0.05)
        raise TimeoutError(f"the target did not come into view; latest truth: {self.latest}")

    def window(self, start: float, until: float = float("inf")) -> list[tuple[float, float, float]]:
        with self._lock:
            return [row for row in self.log if start <= row[0] < until]

    def in_view_since(
        self, start: float, threshold: float = IN_VIEW, until: float = float("inf")
    ) -> tuple[float, int]:
        rows = self.window(start, until)
        return (sum(v > threshold for _, v, _ in rows) / len(rows) if rows else 0.0), len(rows)

    def metrics(self, start: float, until: float = float("inf")) -> dict:
        """In-view fraction, mean normalised centre error while in view, time to first loss, frames."""
        rows = self.window(start, until)
        inside = [e for _, v, e in rows if v > IN_VIEW and not math.isnan(e)]
        first_loss = next((t - start for t, v, _ in rows if v <= IN_VIEW), None)
        return {
            "in_view_fraction": (len(inside) / len(rows)) if rows else 0.0,
            "mean_center_error": sum(inside) / len(inside) if inside else None,
            "time_to_first_loss_s": first_loss,
            "frames": len(rows),
        }
