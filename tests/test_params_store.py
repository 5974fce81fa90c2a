"""Parameter storage: broken files refused at start in one line, --reset-params falls back to the backup,
saves coalesced off the control loop and kept with a backup; STATUSTEXT floods held back; one mission
transfer at a time."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from pymavlink import mavutil

from skytrack.service.params import ParamError, ParamStore
from tests.conftest import free_tcp_port, free_udp_port
from tests.test_mavlink_pymavlink import _param_set

M = mavutil.mavlink


def _sitl_cmd(tmp_path, params, *extra):
    ports = [str(free_udp_port()) for _ in range(6)]
    cmd = [sys.executable, "-m", "skytrack", "sitl", "--params-file", str(params)]
    cmd += ["--run-dir", str(tmp_path / "runs"), "--tcp-port", "0", "--no-camera"]
    for flag, port in zip(("gcs", "api", "gcs-local", "api-local", "onboard", "onboard-local"), ports):
        cmd += [f"--{flag}-port", port]
    cmd += ["--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--duration", "0.5", "--speed", "5"]
    return cmd + list(extra)


@pytest.mark.parametrize(
    "content, reason",
    [
        ("", "empty"),
        ('{"COM_OF_LOSS_T": 3', "not valid JSON"),
        ('{"COM_OF_LOSS_T": "fast"}', "COM_OF_LOSS_T='fast' (not a number)"),
        ('{"COM_OF_LOSS_T": 1e9}', "COM_OF_LOSS_T: 1e+09 is outside 0..60"),
        ('{"CBRK_FLIGHTTERM": 0.5}', "CBRK_FLIGHTTERM: 0.5 is not an integer"),
        ("[1, 2]", "expected a JSON object"),
    ],
)
def test_a_broken_parameter_file_stops_the_start_in_one_line(tmp_path, content, reason):
    params = tmp_path / "params.json"
    params.write_text(content)
    out = subprocess.run(_sitl_cmd(tmp_path, params), capture_output=True, text=True, timeout=90)
    assert out.returncode == 2, out.stderr[-2000:]
    assert str(params) in out.stderr and reason in out.stderr and "--reset-params" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
    assert params.read_text() == content  # nothing overwritten


def test_reset_params_starts_from_the_backup_or_the_defaults(tmp_path):
    params = tmp_path / "params.json"
    params.write_text("{broken")
    params.with_name("params.json.bak").write_text('{"COM_OF_LOSS_T": 4.0}')
    out = subprocess.run(
        _sitl_cmd(tmp_path, params, "--reset-params"), capture_output=True, text=True, timeout=90
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "its backup" in out.stderr
    assert json.loads(params.read_text()) == {"COM_OF_LOSS_T": 4.0}


def test_saves_are_coalesced_fsynced_and_keep_a_backup(tmp_path):
    path = tmp_path / "params.json"
    store = ParamStore(path)
    store.set("COM_OF_LOSS_T", 2.0)
    store.close()
    store = ParamStore(path)
    for i in range(500):  # a flood of sets: one write for many
        store.set("MPC_XY_CRUISE", 3.0 + (i % 10))
    store.set("MPC_XY_CRUISE", 7.5)
    store.close()
    assert json.loads(path.read_text()) == {"COM_OF_LOSS_T": 2.0, "MPC_XY_CRUISE": 7.5}
    backup = json.loads(path.with_name("params.json.bak").read_text())
    assert backup["COM_OF_LOSS_T"] == 2.0  # the file it replaced
    assert ParamStore(path)["MPC_XY_CRUISE"] == 7.5


def test_a_saved_file_is_never_silently_reset(tmp_path):
    path = tmp_path / "params.json"
    path.write_text('{"COM_OF_LOSS_T": NaN}')
    with pytest.raises(ParamError, match="COM_OF_LOSS_T: nan is not a finite number"):
        ParamStore(path)


def test_statustext_floods_are_held_back_per_cause(sitl_process, client_for):
    sitl = sitl_process(speed=1.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    gcs.wait_ready()
    for _ in range(300):  # bad sets: each refused, each a complaint
        gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 1e9, M.MAV_PARAM_TYPE_REAL32)
    replies = 0
    while replies < 400 and gcs.recv("PARAM_VALUE", 1.0) is not None:  # each refusal answers the old value
        replies += 1
    gcs.drain()
    said = [t for t in gcs.statustexts if "COM_OF_LOSS_T" in t]
    assert 1 <= len(said) <= 30, said  # five a second of sim time at most, not 300
    assert _param_set(gcs, "COM_OF_LOSS_T", 2.0, M.MAV_PARAM_TYPE_REAL32) is not None  # still answering


def test_one_mission_transfer_at_a_time(sitl_process, client_for):
    sitl = sitl_process(speed=1.0)
    first = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    first.wait_ready()
    second = client_for(f"udpin:127.0.0.1:{sitl.api_port}")
    second.conn.mav.srcSystem = 254
    second.wait_ready()
    first.mav.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_MISSION)
    assert first.recv("MISSION_REQUEST_INT", 3) is not None  # the first transfer under way
    second.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    ack = second.recv("MISSION_ACK", 3, cond=lambda m: m.target_system == 254)
    assert ack is not None and ack.type == M.MAV_MISSION_DENIED
    # the first one goes on: its next request still comes
    item = (0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, float("nan"))
    first.mav.mission_item_int_send(1, 1, *item, 473977420, 85455940, 10, M.MAV_MISSION_TYPE_MISSION)
    req = first.recv("MISSION_REQUEST_INT", 3, cond=lambda m: m.seq == 1)
    assert req is not None
