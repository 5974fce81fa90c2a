"""The endurance runs, as tests: a flood of malformed MAVLink at a hovering vehicle (20,000 frames by
default, the million-frame benchmark in the slow tier) and the hour-long soak at 10x (slow tier)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from skytrack.service.flood import flood
from tests.conftest import REPO


def test_a_flood_of_malformed_frames_leaves_the_hover_untouched():
    r = flood(frames=20_000, seed=1)
    assert r["crashes"] == 0, r["crash"]
    assert r["still_holding"]
    assert r["drift_horizontal_m"] < 0.3 and r["drift_vertical_m"] < 0.3, r
    assert r["endpoint"]["bad"] > 10_000  # the malformed ones were seen and dropped, not silently lost
    assert all(n > 0 for n in r["by_kind"].values())


def _bench(*args: str, timeout: float) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "skytrack", "bench", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    print(out.stdout)
    return out.stdout


@pytest.mark.slow
def test_a_million_malformed_frames():
    printed = _bench("flood", "--frames", "1000000", timeout=1800)
    assert "crashes 0;" in printed and "still holding" in printed


@pytest.mark.slow
def test_an_hour_of_flight_at_ten_times_real_time(tmp_path):
    printed = _bench(
        "soak", "--sim-seconds", "3600", "--speed", "10", "--run-dir", str(tmp_path), timeout=3600
    )
    assert ": complete" in printed  # and the exit status said memory grew under 5 %
