"""MAVProxy, unmodified, as a ground station over TCP: it connects, loads parameters (over MAVLink FTP),
lists the flight logs, sets a parameter, lists the mission, fence and rally points, arms, takes off,
asks for a mission landing (refused as PX4 refuses it without one) and changes mode."""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from tests.conftest import wait_until

# tests/run.sh installs MAVProxy in its own venv (it needs opencv-python, which clashes with ours)
MAVPROXY = os.environ.get("MAVPROXY") or shutil.which("mavproxy.py") or ""


@pytest.mark.skipif(
    not (MAVPROXY and Path(MAVPROXY).exists()) and not os.environ.get("CI"),
    reason="MAVProxy is not installed (tests/run.sh installs it)",
)
def test_mavproxy_connects_loads_params_arms_and_switches_mode(sitl_process, tmp_path):
    sitl = sitl_process(speed=1.0, args=["--no-camera"])
    proc = subprocess.Popen(
        [
            MAVPROXY,
            "--master",
            f"tcp:127.0.0.1:{sitl.tcp_port}",
            "--nowait",
            "--state-basedir",
            str(tmp_path),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},  # each line as it is printed, not in blocks
    )
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()

    def wait_for(text: str, timeout: float = 30.0) -> None:
        what = f"MAVProxy to print {text!r}; it printed:\n{''.join(out[-60:])}"
        wait_until(lambda: any(text in line for line in out), timeout, what, every_s=0.2)

    def say(cmd: str) -> None:
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()

    try:
        wait_for("online system 1")
        wait_for("parameters (ftp)", 60)  # the parameter list, fetched as @PARAM/param.pck over MAVLink FTP
        say("ftp list /log")
        wait_for("flight-")  # the flight log being written, listed by the FTP server
        say("param set MIS_TAKEOFF_ALT 3")

        def shows_new_value() -> bool:  # MAVProxy shows its cache, which the PARAM_VALUE reply updates
            say("param show MIS_TAKEOFF_ALT")
            return any("MIS_TAKEOFF_ALT  3.0" in line for line in out)

        wait_until(shows_new_value, 15, "MAVProxy to show MIS_TAKEOFF_ALT at 3.0", every_s=1.0)
        for kind in ("waypoints", "fence items", "rally items"):
            say(f"{kind.split()[0].replace('waypoints', 'wp')} list")
            wait_for(f"Requesting 0 {kind}")
        say("arm throttle")
        wait_for("ARMED")
        say("takeoff 5")
        wait_for("Mode TAKEOFF")
        wait_for("Takeoff finished")
        say("land")  # MAVProxy sends DO_LAND_START: CANCELLED with PX4's words, no mission landing here
        wait_for("Planned mission landing not available")
        # MAVProxy 1.8's "mode NAME" is broken against any PX4 (it hands pymavlink's
        # set_mode_px4 a tuple), so use what works with PX4: raw commands with "long".
        say("long DO_SET_MODE 1 3 0")
        wait_for("Mode POSCTL")
        say("long NAV_RETURN_TO_LAUNCH")
        wait_for("Mode RTL")
        assert not any("fence breach" in line for line in out)
    finally:
        proc.kill()
        proc.wait()
