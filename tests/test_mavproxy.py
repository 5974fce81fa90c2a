"""MAVProxy, unmodified, as a ground station over TCP: it connects, loads parameters (over MAVLink FTP),
lists the flight logs, arms and changes mode."""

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
    )
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()

    def wait_for(text: str, timeout: float = 30.0) -> None:
        what = f"MAVProxy to print {text!r}; it printed:\n{''.join(out[-30:])}"
        wait_until(lambda: any(text in line for line in out), timeout, what, every_s=0.2)

    def say(cmd: str) -> None:
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()

    try:
        wait_for("online system 1")
        wait_for("parameters (ftp)", 60)  # the parameter list, fetched as @PARAM/param.pck over MAVLink FTP
        say("ftp list /log")
        wait_for(".tlog")  # the flight log being written, listed by the FTP server
        say("param show MIS_TAKEOFF_ALT")
        wait_for("MIS_TAKEOFF_ALT")
        say("arm throttle")
        wait_for("ARMED")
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
