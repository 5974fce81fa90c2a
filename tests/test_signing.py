"""MAVLink 2 signing: with a key, the SITL signs what it sends and acts only on what is signed with it;
replays, wrong keys and SETUP_SIGNING over an open link are refused; the agent and the MAVSDK scripts carry
the key."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from skytrack.ground import signing
from skytrack.service.signing import SIGNED, SigningGate
from tests.conftest import REPO, free_udp_port, wait_until
from tests.test_live_agent import _wait_status
from tests.test_mavlink_pymavlink import ACCEPTED

M = mavutil.mavlink


def _key_file(tmp_path, name="key.hex", key=None):
    path = tmp_path / name
    signing.write_key(path, key or signing.new_key())
    return path


def _signed_client(client_for, url: str, key: bytes):
    c = client_for(url)
    c.conn.setup_signing(key, sign_outgoing=True, initial_timestamp=signing.now_timestamp())
    return c


def _signer(key: bytes, link_id: int = 3) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = key, True, link_id
    mav.signing.timestamp = signing.now_timestamp()
    return mav


def _request_version(mav: M.MAVLink) -> bytes:
    """A signed (or not) COMMAND_LONG asking for AUTOPILOT_VERSION: each one acted on draws a COMMAND_ACK."""
    return bytes(mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(mav))


def _acks_before_barrier(gcs, sock, target, key: bytes) -> int:
    """Send a fresh signed GET_HOME_POSITION after what was sent before it and count the REQUEST_MESSAGE ACKs
    that come back before its own ACK: the SITL reads one socket's datagrams in order and answers in order,
    so whatever it acted on before the barrier is answered first, however loaded the machine is."""
    barrier = _signer(key, link_id=7)
    sock.sendto(bytes(barrier.command_long_encode(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
                      .pack(barrier)), target)  # fmt: skip
    end, n = time.monotonic() + 30, 0
    while time.monotonic() < end:
        ack = gcs.recv("COMMAND_ACK", 0.5)
        if ack is None:
            continue
        if ack.command == M.MAV_CMD_GET_HOME_POSITION:
            return n
        n += ack.command == M.MAV_CMD_REQUEST_MESSAGE
    raise AssertionError("the barrier's COMMAND_ACK never came")


# ---------------------------------------------------------------------------------------------- key files


@pytest.mark.unit
def test_a_key_file_round_trips_with_mode_0600_and_bad_ones_are_named(tmp_path):
    key = signing.new_key()
    path = _key_file(tmp_path, key=key)
    assert signing.load_key(path) == key
    assert os.stat(path).st_mode & 0o777 == 0o600
    for text, why in (("abc", "expected 64"), ("z" * 64, "not hexadecimal")):
        bad = tmp_path / "bad.hex"
        bad.write_text(text)
        with pytest.raises(signing.KeyFileError, match=f"{bad}.*{why}"):
            signing.load_key(bad)
    with pytest.raises(signing.KeyFileError, match="does not exist"):
        signing.load_key(tmp_path / "missing.hex")


@pytest.mark.unit
def test_setup_signing_only_over_a_secure_link_and_never_armed(tmp_path):
    old, new = signing.new_key(), signing.new_key()
    path = _key_file(tmp_path, key=old)
    gate = SigningGate(path, M.MAVLink(None, srcSystem=1, srcComponent=1))
    unsigned = M.MAVLink(None, srcSystem=255, srcComponent=190)
    setup = unsigned.setup_signing_encode(1, 1, list(new), signing.now_timestamp())
    setup.pack(unsigned)
    assert "refused" in gate.setup(setup, "192.0.2.7", armed=False)  # unsigned, from another machine
    assert gate.key == old
    assert "refused" in gate.setup(setup, "127.0.0.1", armed=True)
    assert gate.key == old
    # signed with the current key, from anywhere: a rotation
    by_holder = _signer(old)
    rotate = by_holder.setup_signing_encode(1, 1, list(new), signing.now_timestamp())
    rotate.pack(by_holder)
    parsed = M.MAVLink(None).parse_char(rotate.get_msgbuf())
    assert gate.setup(parsed, "192.0.2.7", armed=False) == "Signing: on"
    assert gate.key == new and signing.load_key(path) == new
    # all zeros turns it off, as the spec says
    off = unsigned.setup_signing_encode(1, 1, [0] * 32, 0)
    off.pack(unsigned)
    assert gate.setup(off, "127.0.0.1", armed=False) == "Signing: off"
    assert not gate.enabled


@pytest.mark.unit
def test_a_forged_signature_cannot_push_a_stream_clock_ahead(tmp_path):
    key = signing.new_key()
    gate = SigningGate(_key_file(tmp_path, key=key), M.MAVLink(None, srcSystem=1, srcComponent=1))
    parser = M.MAVLink(None)
    forger = _signer(signing.new_key())
    forger.signing.timestamp = signing.now_timestamp() + 10**9  # far in the future, wrong key
    assert gate.check(parser.parse_char(_request_version(forger))).reason == "bad signature"
    honest = _signer(key)
    assert gate.check(parser.parse_char(_request_version(honest))) is SIGNED  # its stream is not poisoned
    replay = _request_version(honest)
    assert gate.check(parser.parse_char(replay)) is SIGNED
    assert gate.check(parser.parse_char(replay)).reason == "replayed"
    stale = _signer(key, link_id=9)
    stale.signing.timestamp = signing.now_timestamp() - 2 * signing_minute()
    assert gate.check(parser.parse_char(_request_version(stale))).reason == "stale timestamp"


def signing_minute() -> int:
    return 60 * 100_000


# ---------------------------------------------------------------------------------------------- the SITL


def test_with_a_key_only_signed_commands_are_acted_on_and_replays_are_refused(
    tmp_path, sitl_process, client_for
):
    key = signing.new_key()
    sitl = sitl_process(speed=1.0, args=["--signing-key", str(_key_file(tmp_path, key=key))])
    gcs = _signed_client(client_for, f"udpin:127.0.0.1:{sitl.gcs_port}", key)
    gcs.wait_ready()
    hb = gcs.recv("HEARTBEAT", 3, cond=lambda m: m.get_srcComponent() == 1)
    assert hb.get_signed()  # what the vehicle sends is signed (and checked by this client)
    target = ("127.0.0.1", sitl.api_local)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    try:
        gcs.drain()
        s.sendto(_request_version(M.MAVLink(None, srcSystem=255, srcComponent=190)), target)  # unsigned
        s.sendto(_request_version(_signer(signing.new_key())), target)  # another key
        assert _acks_before_barrier(gcs, s, target, key) == 0
        good = _request_version(_signer(key))
        s.sendto(good, target)
        assert _acks_before_barrier(gcs, s, target, key) == 1
        s.sendto(good, target)  # the same frame again, and from another address (to the same port)
        stranger.sendto(good, target)
        assert _acks_before_barrier(gcs, s, target, key) == 0
        # arming: refused unsigned (no answer, still disarmed), done signed
        plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
        arm = plain.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        s.sendto(arm.pack(plain), target)
        assert _acks_before_barrier(gcs, s, target, key) == 0
        gcs.drain()  # what follows was sent after the barrier
        hb = gcs.recv("HEARTBEAT", 3, cond=lambda m: m.get_srcComponent() == 1)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    finally:
        s.close()
        stranger.close()
    wait_until(lambda: "signing: refused" in sitl.log.read_text(), 30, "the refusals in the SITL's log")
    sitl.stop()
    log = b"".join(p.read_bytes() for p in sitl.tlogs())
    assert good in log and log.count(good) == 1  # the flight log holds what was acted on, once


def test_the_agent_and_the_mavsdk_scripts_carry_the_key(tmp_path, sitl_process):
    from skytrack.scripts.takeoff_hover import run as takeoff_hover

    path = _key_file(tmp_path)
    sitl = sitl_process(speed=2.0, args=["--signing-key", str(path)])
    status = tmp_path / "agent-status.json"
    agent = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skytrack",
            "agent",
            "--mavlink",
            f"udpin:127.0.0.1:{sitl.onboard_port}",
            "--signing-key",
            str(path),
            "--zenoh-connect",
            sitl.zenoh,
            "--no-multicast-scouting",
            "--detector",
            "none",
            "--status-file",
            str(status),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        _wait_status(status, lambda s: s["autopilot_link"], 60, "the agent's signed autopilot link")
        figures = asyncio.run(
            takeoff_hover(f"udpin://127.0.0.1:{sitl.api_port}", altitude_m=5.0, hover_s=1.0, signing_key=path)
        )
        assert figures["disarmed"] == "yes"
    finally:
        agent.terminate()
        agent.wait(15)
    sitl.stop()
    assert "signing: refused" not in sitl.log.read_text()  # the agent's and MAVSDK's traffic was all signed


def test_without_the_key_the_scripts_cannot_fly_it(tmp_path, sitl_process):
    from skytrack.scripts.common import connect, disconnect

    sitl = sitl_process(speed=1.0, args=["--signing-key", str(_key_file(tmp_path))])

    async def try_arm() -> str:
        from mavsdk.asyncio.plugins.action import ActionAsync

        mavsdk, drone = await connect(f"udpin://127.0.0.1:{sitl.api_port}", timeout_s=30)
        try:
            await asyncio.wait_for(ActionAsync(drone).arm(), 10)
            return "armed"
        except Exception as exc:  # ActionError, or no answer at all
            return type(exc).__name__
        finally:
            disconnect(mavsdk)

    assert asyncio.run(try_arm()) != "armed"  # MAVSDK hears the vehicle, but its commands go unanswered
    wait_until(lambda: "signing: refused" in sitl.log.read_text(), 30, "the refusals in the SITL's log")


def test_a_bad_key_file_stops_the_start_in_one_line(tmp_path):
    bad = tmp_path / "bad.hex"
    bad.write_text("00" * 31)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "skytrack",
            "sitl",
            "--signing-key",
            str(bad),
            "--no-camera",
            "--run-dir",
            str(tmp_path / "runs"),
            "--params-file",
            str(tmp_path / "p.json"),
            "--gcs-local-port",
            str(free_udp_port()),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode != 0
    assert f"signing key file {bad}: expected 64 hexadecimal characters, found 62" in out.stderr
    assert "Traceback" not in out.stderr
