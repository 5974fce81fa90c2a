"""Several vehicles as PX4 SITL runs them: `skytrack sitl -i N` is instance N (system id N+1, every port
moved by N, its own Zenoh name, home and log folder), and MAV_SYS_ID is honoured across restarts.

The port layout is checked on the configuration; the processes get free ports (given explicitly, which wins
over the instance's), so that two test runs can share a machine."""

from __future__ import annotations

import math

from pymavlink import mavutil

from skytrack.service.config import INSTANCE_SPACING_M, SitlConfig
from tests.conftest import MavClient, SitlProcess
from tests.test_mavlink_pymavlink import _decode, _param_set

M = mavutil.mavlink


def test_instance_n_moves_every_port_as_px4_does():
    base = SitlConfig.load(None)
    assert base.mavlink.system_id is None and base.vehicle_name == "vehicle1" and base.log_dir == base.run_dir
    cfg = SitlConfig.load(None, instance=3)
    m = cfg.mavlink
    assert m.system_id == 4
    assert (m.api_port, m.api_local_port, m.gcs_local_port) == (14543, 14583, 18573)
    assert (m.onboard_port, m.onboard_local_port, m.tcp_port) == (14033, 14283, 5763)
    assert m.gcs_port == 14550  # PX4 sends every instance to the one ground station
    assert cfg.zenoh.listen == ["tcp/127.0.0.1:7450"] and cfg.vehicle_name == "vehicle4"
    assert cfg.log_dir == cfg.run_dir / "3" and cfg.params_file == cfg.run_dir / "3" / "params.json"
    assert cfg.vehicle.home_lon_deg > base.vehicle.home_lon_deg
    # what is given explicitly wins over the instance's layout
    cfg = SitlConfig.load(None, instance=3, mavlink__api_port=9000, mavlink__system_id=9, vehicle_name="x")
    assert (cfg.mavlink.api_port, cfg.mavlink.api_local_port, cfg.mavlink.system_id) == (9000, 14583, 9)
    assert cfg.vehicle_name == "x"


def _heartbeat_from(client: MavClient):
    client.wait_ready()
    return client.recv("HEARTBEAT", 5, cond=lambda m: m.get_srcComponent() == 1)


def test_two_instances_at_once_each_its_own_vehicle(tmp_path):
    for n in (1, 2):
        (tmp_path / f"i{n}").mkdir()
    procs = [SitlProcess(tmp_path / f"i{n}", speed=2.0, args=["-i", str(n)]) for n in (1, 2)]
    clients: list[MavClient] = []
    try:
        for p in procs:
            p.start()
        homes = []
        for n, p in zip((1, 2), procs):
            client = MavClient(f"udpin:127.0.0.1:{p.gcs_port}")
            clients.append(client)
            hb = _heartbeat_from(client)
            assert hb is not None and hb.get_srcSystem() == n + 1
            client.mav.command_long_send(n + 1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
            homes.append(client.recv("HOME_POSITION", 5))
            # the system id is MAV_SYS_ID's, and commands to this system are answered
            client.mav.param_request_read_send(n + 1, 1, b"MAV_SYS_ID", -1)
            sys_id = client.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "MAV_SYS_ID")
            assert sys_id is not None and _decode(sys_id) == n + 1
        # spawned apart: homes INSTANCE_SPACING_M apart east, local origins at each vehicle's own spawn
        d_east = (homes[1].longitude - homes[0].longitude) * 1e-7 * 111_320 * math.cos(math.radians(47.4))
        assert abs(d_east - INSTANCE_SPACING_M) < 0.5, d_east
        for client in clients:
            pos = client.recv("LOCAL_POSITION_NED", 5)
            assert math.hypot(pos.x, pos.y) < 0.5
        for n, p in zip((1, 2), procs):
            assert p.stop() == 0
            assert list((p.run_dir / str(n)).glob("*.tlog")), "each instance logs in its own folder"
    finally:
        for c in clients:
            c.close()
        for p in procs:
            p.stop()


def test_mav_sys_id_is_honoured_across_restarts(sitl_process, client_for):
    sitl = sitl_process(speed=2.0)
    gcs = client_for(f"udpin:127.0.0.1:{sitl.gcs_port}")
    assert _heartbeat_from(gcs).get_srcSystem() == 1
    assert _param_set(gcs, "MAV_SYS_ID", 7, M.MAV_PARAM_TYPE_INT32) is not None
    assert sitl.stop() == 0
    gcs.close()
    again = sitl_process(speed=2.0)  # the same parameter file
    gcs = client_for(f"udpin:127.0.0.1:{again.gcs_port}")
    assert _heartbeat_from(gcs).get_srcSystem() == 7


def test_one_mavsdk_script_flies_two_instances_at_once(tmp_path):
    import asyncio

    from skytrack.scripts.fleet import run as fly_fleet

    for n in (1, 2):
        (tmp_path / f"i{n}").mkdir()
    procs = [SitlProcess(tmp_path / f"i{n}", speed=4.0, args=["-i", str(n)]) for n in (1, 2)]
    try:
        for p in procs:
            p.start()
        addresses = [f"udpin://127.0.0.1:{p.api_port}" for p in procs]
        figures = asyncio.run(asyncio.wait_for(fly_fleet(addresses, altitude_m=5.0, hover_s=2.0), 180))
        assert [f["disarmed"] for f in figures] == ["yes", "yes"]
        assert abs(figures[0]["altitude_m"] - 5.0) < 0.5 and abs(figures[1]["altitude_m"] - 8.0) < 0.5
        for p in procs:
            assert p.stop() == 0
    finally:
        for p in procs:
            p.stop()
