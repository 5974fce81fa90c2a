"""The agent says at once when its Zenoh endpoint or its autopilot cannot be reached, keeps retrying, and
says so again when they answer: no silence in peer mode, no traceback in client mode."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.conftest import REPO, free_tcp_port, free_udp_port, wait_until


def _agent(tmp_path, zenoh: str, mode: str) -> tuple[subprocess.Popen, object]:
    log = tmp_path / f"agent-{mode}.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "skytrack", "agent", "--zenoh-mode", mode, "--zenoh-connect", zenoh,
         "--no-multicast-scouting", "--detector", "none", "--mavlink", f"udpin:127.0.0.1:{free_udp_port()}"],
        cwd=REPO, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    return proc, log


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_an_unreachable_zenoh_endpoint_and_autopilot_are_said_at_once_and_retried(tmp_path, mode):
    port = free_tcp_port()
    zenoh = f"tcp/127.0.0.1:{port}"
    agent, log = _agent(tmp_path, zenoh, mode)
    said = {"client": f"Zenoh: cannot reach {zenoh}", "peer": f"Zenoh: no peer reached at {zenoh}"}[mode]
    try:
        wait_until(lambda: said in log.read_text(), 60, f"the agent saying {said!r}")
        if mode == "peer":  # (in client mode the agent waits for its router before anything else)
            wait_until(
                lambda: "no autopilot on udpin:127.0.0.1:" in log.read_text(), 60, "the missing autopilot"
            )
        time.sleep(3.0)  # a few retries
        assert agent.poll() is None, log.read_text()
        # a Zenoh peer appears where the agent looks: it connects and says so
        from skytrack.ground.zenoh_io import ZenohConfig, open_session

        router = open_session(ZenohConfig(mode="peer", listen=[zenoh], multicast_scouting=False))
        try:
            wait_until(
                lambda: "Zenoh: connected" in log.read_text(), 60, "the agent connecting once it answers"
            )
        finally:
            router.close()
        assert "Traceback" not in log.read_text()
    finally:
        agent.terminate()
        agent.wait(15)
