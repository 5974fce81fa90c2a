"""Zenoh's own access control and TLS as a configuration (`--zenoh-config FILE`), not a home-made scheme:
with usernames and an ACL on the SITL's session, only the agent's user reads the camera and an intruder's
frames on the camera key never reach it; with TLS only a client that trusts the SITL's certificate
connects."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from skytrack.ground import wire
from skytrack.ground.zenoh_io import ZenohConfig, open_session
from tests.conftest import REPO, free_tcp_port, wait_until

ACL = {
    "enabled": True,
    "default_permission": "deny",
    "rules": [
        {
            "id": "camera",
            "messages": ["put", "declare_subscriber"],
            "flows": ["egress", "ingress"],
            "permission": "allow",
            "key_exprs": ["skytrack/v1/*/camera/**"],
        },
    ],
    "subjects": [{"id": "agents", "usernames": ["agent"]}],
    "policies": [{"rules": ["camera"], "subjects": ["agents"]}],
}


def _write(path, config: dict):
    path.write_text(json.dumps(config))
    return path


def _client(tmp_path, name: str, connect: str, config: dict | None = None) -> ZenohConfig:
    file = _write(tmp_path / f"{name}.json5", config) if config is not None else None
    return ZenohConfig(mode="client", connect=[connect], config_file=file)


def _opens(zc: ZenohConfig) -> bool:
    try:
        open_session(zc).close()
        return True
    except Exception:  # zenoh.ZError: nothing listens there yet, or it refuses us
        return False


def _probe(zc: ZenohConfig, seconds: float = 2.0) -> dict:
    cmd = [sys.executable, "-m", "skytrack", "probe", "--seconds", str(seconds), "--zenoh-mode", zc.mode,
           "--no-multicast-scouting", *(a for e in zc.connect for a in ("--zenoh-connect", e))]  # fmt: skip
    if zc.config_file is not None:
        cmd += ["--zenoh-config", str(zc.config_file)]
    out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=seconds + 60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_with_an_acl_only_the_agents_user_reads_the_camera_and_an_intruder_cannot_feed_it(
    tmp_path, sitl_process
):
    users = tmp_path / "users.txt"
    users.write_text("agent:agent-secret\nintruder:intruder-secret\n")
    sitl_cfg = {"transport": {"auth": {"usrpwd": {"dictionary_file": str(users)}}}, "access_control": ACL}
    sitl = sitl_process(speed=1.0, args=["--zenoh-config", str(_write(tmp_path / "sitl.json5", sitl_cfg))])

    def user(name, password):
        return {"transport": {"auth": {"usrpwd": {"user": name, "password": password}}}}

    agent_cfg = _client(tmp_path, "agent", sitl.zenoh, user("agent", "agent-secret"))
    wait_until(lambda: _opens(agent_cfg), 60, "the SITL's Zenoh session")
    assert _probe(agent_cfg)["frames"] > 0  # the agent's user gets the camera, through the CLI's flag

    with pytest.raises(Exception, match="Unable to connect"):  # a wrong password, or none, is not let in
        open_session(_client(tmp_path, "wrong", sitl.zenoh, user("agent", "guess")))
    with pytest.raises(Exception, match="Unable to connect"):
        open_session(_client(tmp_path, "anonymous", sitl.zenoh))

    reader = open_session(agent_cfg)
    intruder = open_session(_client(tmp_path, "intruder", sitl.zenoh, user("intruder", "intruder-secret")))
    sources: list[str] = []
    try:
        key = wire.image_key("vehicle1")
        sub = reader.declare_subscriber(
            key, lambda s: sources.append(str(s.source_info.source_id.zid) if s.source_info else "unsigned")
        )
        fake = intruder.declare_publisher(key)
        wait_until(lambda: len(sources) > 5, 30, "the SITL's frames at the agent's user")
        import zenoh

        for i in range(200):  # the intruder floods the camera key, its frames stamped with its own source
            fake.put(b"\x00" * 64, attachment=b"forged", source_info=zenoh.SourceInfo(fake.id, i))
        seen = len(sources)
        wait_until(lambda: len(sources) > seen + 10, 30, "more of the SITL's frames after the flood")
        assert str(intruder.zid()) not in sources  # not one forged frame got through
        assert len(set(sources)) == 1 and "unsigned" not in sources  # every frame came from the SITL
        sub.undeclare()
    finally:
        intruder.close()
        reader.close()


def _certificates(folder):
    """A throwaway CA and a certificate for localhost signed by it (openssl)."""
    run = lambda *a: subprocess.run(a, cwd=folder, check=True, capture_output=True)  # noqa: E731
    run("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.crt",
        "-subj", "/CN=skytrack test CA", "-days", "2")  # fmt: skip
    run("openssl", "req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out", "server.csr",
        "-subj", "/CN=localhost")  # fmt: skip
    (folder / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run("openssl", "x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "server.crt", "-days", "2", "-extfile", "san.ext")  # fmt: skip
    return folder / "ca.crt", folder / "server.key", folder / "server.crt"


def test_over_tls_only_a_client_that_trusts_the_sitls_certificate_connects(tmp_path, sitl_process):
    ca, key, cert = _certificates(tmp_path)
    tls = f"tls/localhost:{free_tcp_port()}"
    sitl_cfg = {
        "transport": {"link": {"tls": {"listen_private_key": str(key), "listen_certificate": str(cert)}}}
    }
    sitl_process(
        speed=1.0,
        args=["--zenoh-listen", tls, "--zenoh-config", str(_write(tmp_path / "sitl.json5", sitl_cfg))],
    )
    trusting = _client(
        tmp_path, "trusting", tls, {"transport": {"link": {"tls": {"root_ca_certificate": str(ca)}}}}
    )
    wait_until(lambda: _opens(trusting), 60, "the SITL's Zenoh session over TLS")
    assert _probe(trusting)["frames"] > 0
    with pytest.raises(Exception, match="Unable to connect"):  # a client that does not know the CA
        open_session(_client(tmp_path, "untrusting", tls))
    plain = ZenohConfig(mode="client", connect=[tls.replace("tls/", "tcp/")])
    with pytest.raises(Exception, match="Unable to connect"):  # plain TCP to the TLS port
        open_session(plain)
