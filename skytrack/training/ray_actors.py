"""Training's environment actors and evaluation's sweeps on Ray: one machine or a cluster, the same code.

`connect(address)` joins the Ray cluster at `address` (or RAY_ADDRESS) or, with neither, starts a local Ray
for this process. `RayActor` is the learner's handle on one environment actor (`actor.Actor`) in a Ray worker
process: the actors spread over the cluster's nodes, each round's weights go through the object store once,
and an actor whose process dies is restarted by Ray (a fresh environment, the same seed stream) and its
round flown again; the learner reports the restart and goes on.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

log = logging.getLogger("skytrack.train")

PLACE_TIMEOUT_S = 120.0  # an actor the cluster cannot place in this time is an error, not a hang


class RayError(RuntimeError):
    """Ray could not be reached or could not run what was asked; says why."""


def _reachable(address: str, timeout_s: float = 5.0) -> None:
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise RayError(f"Ray address {address!r}: expected HOST:PORT (e.g. 10.0.0.5:6379)")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RayError(f"Ray cluster at {address} is unreachable: {exc.strerror or exc}") from None


def connect(address: str | None = None, cpus: int | None = None) -> str:
    """Join the cluster at `address` (else RAY_ADDRESS), or start a local Ray with `cpus` CPUs; returns
    what it joined ("local" or the address)."""
    import ray

    address = address or os.environ.get("RAY_ADDRESS") or None
    if ray.is_initialized():
        return address or "local"
    if address and address != "auto":
        _reachable(address)
    try:
        if address:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=True)
        else:
            os.environ.setdefault("RAY_DISABLE_USAGE_STATS", "1")  # no network calls from a local Ray
            ray.init(
                num_cpus=cpus or os.cpu_count() or 1,
                include_dashboard=False,
                logging_level=logging.WARNING,
                log_to_driver=True,
            )
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise RayError(f"Ray at {address or 'a local cluster'} could not be joined: {exc}") from None
    return address or "local"


def connected() -> bool:
    import ray

    return ray.is_initialized()


def disconnect() -> None:
    """Leave the cluster (a local Ray started by connect() stops with it)."""
    import ray

    ray.shutdown()


class _ActorHost:
    """What runs in the Ray worker: the environment actor, with one thread for OpenCV and torch."""

    def __init__(self, args, index: int, first_step: int) -> None:
        import cv2

        from skytrack.training.actor import Actor

        cv2.setNumThreads(1)  # one core per actor: OpenCV's own threads would fight the other actors
        self.actor = Actor(args, index, first_step)

    def where(self) -> tuple[int, str]:
        import ray

        return os.getpid(), ray.get_runtime_context().get_node_id()

    def fly(self, weights: dict[str, np.ndarray], first_step: int, steps: int, n_envs: int) -> dict:
        out = self.actor.fly(weights, first_step, steps, n_envs)
        out["pid"] = os.getpid()
        return out

    def close(self) -> None:
        self.actor.close()


class RayActor:
    """The learner's handle on one environment actor: start(weights, ...) then result(), round by round."""

    def __init__(self, args, index: int, first_step: int) -> None:
        import ray

        remote = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(_ActorHost)
        self.index = index
        self.handle = remote.options(scheduling_strategy="SPREAD").remote(args, index, first_step)
        self.pid: int | None = None
        self.node: str | None = None
        self.restarts = 0
        self._pending = None

    def wait_ready(self) -> None:
        import ray

        ref = self.handle.where.remote()
        ready, _ = ray.wait([ref], timeout=PLACE_TIMEOUT_S)
        if not ready:
            cpus = ray.cluster_resources().get("CPU", 0)
            raise RayError(
                f"actor {self.index} was not placed within {PLACE_TIMEOUT_S:.0f} s: the cluster has {cpus:g} "
                "CPUs free for its actors (one each)"
            )
        try:
            self.pid, self.node = ray.get(ref)
        except ray.exceptions.RayError as exc:  # its environment could not be built: the cause is in exc
            raise RayError(f"actor {self.index} could not start: {exc}") from None

    def start(self, weights, first_step: int, steps: int, n_envs: int) -> None:
        self._pending = self.handle.fly.remote(weights, first_step, steps, n_envs)

    def result(self) -> dict[str, np.ndarray]:
        import ray

        try:
            out = ray.get(self._pending)
        except ray.exceptions.RayError as exc:
            raise RayError(f"actor {self.index} failed: {exc}") from None
        pid = out.pop("pid")
        if self.pid is not None and pid != self.pid:
            self.restarts += 1
            log.warning(
                "actor %d died (pid %s); Ray restarted it as pid %s and it flew its round",
                self.index,
                self.pid,
                pid,
            )
            print(f"actor {self.index} died (pid {self.pid}); Ray restarted it as pid {pid}", flush=True)
        self.pid = pid
        return out

    def close(self) -> None:
        import ray

        try:
            ray.get(self.handle.close.remote(), timeout=10)
        except Exception:  # closing a dead or unreachable actor: nothing left to close
            pass
        ray.kill(self.handle, no_restart=True)


def put(value: Any):
    """The value in Ray's object store, once for every actor that reads it."""
    import ray

    return ray.put(value)


def sweep(fn: Callable, calls: Iterable[tuple], cpus_per_task: float = 1.0) -> Iterator[tuple[tuple, Any]]:
    """fn(*call) for every call as Ray tasks over the cluster, yielding (call, result) as each finishes.
    A task whose worker dies is retried by Ray; one that raises is reported with its call."""
    import ray

    remote = ray.remote(num_cpus=cpus_per_task, max_retries=3)(fn)
    pending = {remote.remote(*call): call for call in calls}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        call = pending.pop(done[0])
        try:
            yield call, ray.get(done[0])
        except ray.exceptions.RayTaskError as exc:
            raise RayError(f"{getattr(fn, '__name__', fn)}{call} failed: {exc.cause or exc}") from None
