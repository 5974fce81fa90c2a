"""Lockstep runs are bit-for-bit repeatable for a seed, gusts and sensor noise included; so is a tracker's
evaluation, whatever thread count its caller runs at."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits

from skytrack.agent.evaluation import run_sequence
from skytrack.agent.trackers import make_tracker
from skytrack.sim import VehicleConfig, WindConfig
from skytrack.training.tracker import SequenceMaker
from tests.conftest import lockstep_sitl


def _fly(seed: int) -> list[tuple]:
    sim = lockstep_sitl(seed=seed, vehicle=VehicleConfig(wind=WindConfig(north_mps=2.0, gust_std_mps=1.0)))
    sim.autopilot.arm()
    sim.autopilot.takeoff()
    out = []
    for _ in range(10):
        sim.step(250)
        s = sim.vehicle.state()
        out.append((s.position, s.velocity, s.attitude, s.battery_charge))
    return out


def test_same_seed_same_flight_bit_for_bit():
    assert _fly(7) == _fly(7)


def test_other_seed_other_gusts():
    assert _fly(7) != _fly(8)


def test_a_tracker_evaluation_is_the_same_on_one_thread_or_two():
    """The default tracker's matrix products sum in another order on two threads (boxes 1e-6 pixel apart
    after 30 frames): evaluations pin the thread pools, so in-process and Ray runs measure the same."""
    seq = SequenceMaker(11).sequence(30)
    boxes = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads):
            boxes.append(run_sequence(make_tracker("cf-dqn"), seq).boxes)
    assert np.array_equal(boxes[0], boxes[1])
