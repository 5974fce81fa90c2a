"""MAVSDK's own Python examples, unmodified but for the connection URL, against a real `skytrack sitl`:
both flavours, the classic gRPC package (`mavsdk` 3.x, MAVSDK-Python's examples/) and the native binding
the project uses (`mavsdk` 4.x, MAVSDK's py/mavsdk/examples/asyncio/).

The examples are MAVSDK's (BSD-3-Clause), not the project's: it carries no copies, and nothing here
downloads them. Point the suite at checkouts, and at an interpreter with the classic package:

    git clone https://github.com/mavlink/MAVSDK-Python && git clone https://github.com/mavlink/MAVSDK
    python3 -m venv .venv-mavsdk3 && .venv-mavsdk3/bin/pip install 'mavsdk<4'
    export SKYTRACK_MAVSDK_EXAMPLES=MAVSDK-Python/examples SKYTRACK_MAVSDK3_PYTHON=.venv-mavsdk3/bin/python
    export SKYTRACK_MAVSDK_NATIVE_EXAMPLES=MAVSDK/py/mavsdk/examples/asyncio
    .venv/bin/pytest tests/test_mavsdk_examples.py

Without those folders the tests are skipped, saying why. Each example runs in its own process against its
own SITL; the only change is its connection URL (the `system_address` argument, the URL string, or the
command-line argument the example asks for), which becomes the SITL's offboard-API link (PX4's 14540, a
free port here). An example passes when it ends by itself with exit code 0 (or, for those that run until
stopped, is still running after its time), prints no traceback, prints what it prints against PX4 SITL,
and the SITL's flight log shows what the example asked for (its modes, the files it downloaded).
docs/autopilot.md has the table of the last run.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from pymavlink import mavutil

from skytrack.service.modes import FlightMode
from tests.conftest import REPO

EXAMPLES_ENV, NATIVE_ENV = "SKYTRACK_MAVSDK_EXAMPLES", "SKYTRACK_MAVSDK_NATIVE_EXAMPLES"
PYTHON_ENV = "SKYTRACK_MAVSDK3_PYTHON"  # the interpreter with the classic package (default: this one)
MAVSDK_SERVER_PORT = 50051  # the classic package's mavsdk_server; ftp_list_dir.py expects one running there


@dataclass(frozen=True)
class Example:
    seconds: float  # how long it may take (with `endless`: how long it runs before it is stopped)
    expect: tuple[str, ...] = ()  # regular expressions its output must contain
    endless: bool = False  # it loops until stopped: passes if it is still running after `seconds`
    modes: tuple[str, ...] = ()  # flight modes (FlightMode names) the flight log must show
    server: bool = False  # it talks to a running mavsdk_server instead of starting its own
    downloads: str = ""  # a glob: the files it saves must be the start of the SITL's flight log
    args: tuple[str, ...] = ()  # its command line; "{url}" stands for the connection URL


# MAVSDK-Python's examples/ (the gRPC API), run by SKYTRACK_MAVSDK3_PYTHON
EXAMPLES: dict[str, Example] = {
    "takeoff_and_land": Example(60, (r"-- Taking off", r"-- Landing"), modes=("TAKEOFF",)),
    "offboard_velocity_ned": Example(90, (r"-- Go East 2 m/s", r"-- Stopping offboard"), modes=("OFFBOARD",)),
    "offboard_position_ned": Example(
        90, (r"turn to face South", r"-- Stopping offboard"), modes=("OFFBOARD",)
    ),
    "offboard_attitude": Example(
        60, (r"-- Hover at 60% thrust", r"-- Stopping offboard"), modes=("OFFBOARD",)
    ),
    "goto": Example(40, (r"Staying connected",), endless=True, modes=("HOLD",)),
    "do_orbit": Example(120, (r"Do orbit",), modes=("ORBIT",)),  # it ends as it commands Return
    "mission": Example(240, (r"Mission progress: 3/3",), modes=("MISSION",)),
    "mission_raw": Example(40, (r"-- Done",)),
    "offboard_velocity_body": Example(
        120, (r"-- Fly a circle sideways", r"-- Stopping offboard"), modes=("OFFBOARD",)
    ),
    "all_params": Example(40, (r"MPC_XY_VEL_MAX: ", r"SYS_FAILURE_EN: 0")),
    "tune": Example(30, (r"Tune played",)),  # PLAY_TUNE_V2: the simulated vehicle has no buzzer to play it
    "telemetry": Example(15),  # its run() only starts the printing tasks: it ends at once, also against PX4
    # MAVSDK 3.x shows the hash's first 10 hex digits, the 10th overwritten by its string's NUL (as with PX4)
    "firmware_version": Example(30, (r"flight_sw_git_hash: [0-9a-f]{9}",)),
    "calibration": Example(120, (r"-- Board level calibration finished",)),
    "failure_injection": Example(90, (r"-- Disabling failure injection",), modes=("LAND",)),
    "follow_me_example": Example(90, (r"-- Stopping Follow Me Mode", r"-- Landing"), modes=("FOLLOW",)),
    # its progress line shows only for logs of more than a few kB: the download itself is checked
    "logfile_download": Example(60, (r"Log 0 from ", r"Downloading: log 0"), downloads="log-*.ulog"),
    "ftp_list_dir": Example(30, (r"directory list .*log",), server=True),
    "gimbal": Example(60, (r"Setting RoI",)),
}

# MAVSDK's py/mavsdk/examples/asyncio (the native binding), run by this project's interpreter
NATIVE_EXAMPLES: dict[str, Example] = {
    "takeoff_and_land": Example(60, (r"Found valid autopilot", r"Mission complete!"), modes=("TAKEOFF",)),
    # (MAVSDK 4.1.0's subscribe_position printed 0.0 m all along while the flight log shows the climb)
    "telemetry": Example(
        90, (r"Position update: Lat=47\.39", r"Landed state: ", r"Mission complete!"), modes=("TAKEOFF",)
    ),
    "calibration": Example(120, (r"All calibrations completed!",)),
    "mission": Example(
        300,
        (r"Mission status update: 2 / 6", r"Mission paused", r"Disarmed, exiting"),
        modes=("MISSION", "RTL"),
        args=("{url}",),
    ),
    "params": Example(40, (r"MPC_XY_VEL_MAX: ",), args=("{url}", "get_all")),
}


def _examples_dir(env: str) -> Path:
    where = os.environ.get(env)
    if not where:
        pytest.skip(f"{env} is not set: MAVSDK's upstream examples are not here")
    path = Path(where)
    if not path.is_dir():
        pytest.fail(f"{env}={where}: no such folder")
    return path


def _server_port_free() -> None:
    """Each classic example starts its own mavsdk_server on MAVSDK_SERVER_PORT: one left over from another
    run would take the example's calls to another vehicle."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", MAVSDK_SERVER_PORT))
        except OSError:
            pytest.fail(f"port {MAVSDK_SERVER_PORT} is taken: another mavsdk_server runs (one run at a time)")


def _stop_group(proc: subprocess.Popen) -> None:
    """Stop a process and what it started (the classic example's mavsdk_server), as closing its terminal
    would (SIGTERM: Ctrl-C's SIGINT would add Python's KeyboardInterrupt traceback to the output)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass


def with_url(source: str, url: str, from_argv: bool = False) -> str:
    """The example with its connection URL, and only that, replaced (one that reads the URL from its
    command line stays as it is)."""
    out, n = re.subn(r'system_address\s*=\s*"[^"]*"', f'system_address="{url}"', source)
    if n == 0:
        out, n = re.subn(r'"(?:udp|udpin|udpout|tcp|tcpin|tcpout)://[^"]*"', f'"{url}"', source)
    assert n >= 1 or from_argv, "the example names no connection URL"
    return out


def _flight_log(tlog: Path) -> set[str]:
    """The flight modes the autopilot's HEARTBEATs reported."""
    log = mavutil.mavlink_connection(str(tlog))
    modes = set()
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        if m.get_srcComponent() == 1 and (mode := FlightMode.from_custom_mode(m.custom_mode)) is not None:
            modes.add(mode.name)
    return modes


def _mavsdk_server(python: str, url: str) -> subprocess.Popen:
    found = subprocess.run(
        [python, "-c", "import mavsdk, os; print(os.path.dirname(mavsdk.__file__))"],
        capture_output=True,
        text=True,
        check=True,
    )
    binary = Path(found.stdout.strip()) / "bin" / "mavsdk_server"
    assert binary.exists(), f"no mavsdk_server at {binary}"
    return subprocess.Popen(
        [str(binary), "-p", str(MAVSDK_SERVER_PORT), url],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _run_example(example: Example, name: str, path: Path, python: str, sitl_process, tmp_path: Path) -> None:
    sitl = sitl_process(speed=1.0)
    url = f"udpin://127.0.0.1:{sitl.api_port}"
    script = tmp_path / path.name
    script.write_text(with_url(path.read_text(), url, from_argv=any("{url}" in a for a in example.args)))
    server = _mavsdk_server(python, url) if example.server else None
    proc = subprocess.Popen(
        [python, str(script), *(a.format(url=url) for a in example.args)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # its own group: the mavsdk_server it starts goes with it
    )
    try:
        output, _ = proc.communicate(timeout=example.seconds)
        still_running = False
    except subprocess.TimeoutExpired:
        _stop_group(proc)
        output, _ = proc.communicate(timeout=10)
        still_running = True
    finally:
        _stop_group(proc)  # a mavsdk_server outlives the example that started it
        if server is not None:
            _stop_group(server)
    print(output[-4000:])
    assert "Traceback" not in output, output[-2000:]
    if example.endless:
        assert still_running, f"{name} ended by itself: {output[-1000:]}"
    else:
        assert not still_running, f"{name} did not finish in {example.seconds:.0f} s"
        assert proc.returncode == 0, output[-2000:]
    for pattern in example.expect:
        assert re.search(pattern, output), f"{name}: no {pattern!r} in its output"
    assert sitl.stop() == 0
    flown = sitl.tlogs()[-1]
    for saved in sorted(tmp_path.glob(example.downloads)) if example.downloads else []:
        data = saved.read_bytes()
        assert data and flown.read_bytes().startswith(data), f"{saved.name}: not the flight log's start"
    if example.downloads:
        assert list(tmp_path.glob(example.downloads)), f"{name} saved nothing"
    modes = _flight_log(flown)
    assert set(example.modes) <= modes, f"modes flown: {sorted(modes)}"


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_mavsdk_python_example_runs_unmodified(name, sitl_process, tmp_path):
    folder = _examples_dir(EXAMPLES_ENV)
    _server_port_free()
    python = os.environ.get(PYTHON_ENV) or sys.executable
    _run_example(EXAMPLES[name], name, folder / f"{name}.py", python, sitl_process, tmp_path)


@pytest.mark.parametrize("name", sorted(NATIVE_EXAMPLES))
def test_mavsdk_native_example_runs_unmodified(name, sitl_process, tmp_path):
    folder = _examples_dir(NATIVE_ENV)
    _run_example(NATIVE_EXAMPLES[name], name, folder / f"{name}.py", sys.executable, sitl_process, tmp_path)


def test_only_the_url_changes_and_a_missing_folder_is_named(monkeypatch):
    grpc = 'drone = System()\nawait drone.connect(system_address="udp://:14540")\nprint("udp")\n'
    assert with_url(grpc, "udpin://127.0.0.1:5") == grpc.replace("udp://:14540", "udpin://127.0.0.1:5")
    native = 'await mavsdk.add_any_connection("udpin://0.0.0.0:14540")\n'
    assert with_url(native, "udpin://127.0.0.1:5") == native.replace("0.0.0.0:14540", "127.0.0.1:5")
    monkeypatch.setenv(EXAMPLES_ENV, str(REPO / "no-such-folder"))
    with pytest.raises(pytest.fail.Exception, match="no such folder"):
        _examples_dir(EXAMPLES_ENV)
