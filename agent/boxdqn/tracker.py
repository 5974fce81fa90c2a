"""DqnTracker: the cues, the Q-network's box actions, the refiner's reading, re-detection, per frame."""

from __future__ import annotations

import math

import numpy as np

from skytrack.agent.boxdqn import refiner
from skytrack.agent.boxdqn.actions import HISTORY, MAX_STEPS, STOP, apply_action
from skytrack.agent.boxdqn.adaptation import adapt
from skytrack.agent.boxdqn.appearance import Appearance, colour_score
from skytrack.agent.boxdqn.numeric import clamp
from skytrack.agent.boxdqn.qnet import NumpyQNet, load_weights
from skytrack.agent.boxdqn.redetection import FOUND_PSR, LOST_PEAK, LOST_PSR, PEAK_RATE, redetect
from skytrack.agent.boxdqn.scale_filter import SCALE_RATE, ScaleModel
from skytrack.agent.boxdqn.state import state
from skytrack.agent.interfaces import Box, Tracker

MAX_ASPECT_CHANGE = 3.0  # the box's aspect ratio stays within this factor of the first frame's
FILTER_RATE = 0.02


class DqnTracker(Tracker):
    """init/update tracker; in mode "policy", `policy(state, box) -> action` picks the actions.

    mode "dqn": the Q-network's greedy actions; "peak": no Q-network, where the merged cues peak at the
    filter's best scale (the ablation); "policy": actions from a callable (training)."""

    def __init__(
        self,
        weights: dict[str, np.ndarray] | None = None,
        mode: str = "dqn",
        policy=None,
        name: str | None = None,
        adapt: bool = False,
        scale: bool = False,
        refine: bool = False,
    ) -> None:
        if mode == "dqn":
            self.weights = weights if weights is not None else load_weights()
        self.adapt, self.scale_filter = adapt, scale
        self.refiner = None
        if refine:
            self.refiner = refiner.load()
        self.mode, self.policy = mode, policy
        self.name = name or ("dqn" if mode == "dqn" else f"dqn-{mode}")
        self.steps_taken = 0

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.box = np.array(box, float)
        if self.box.shape != (4,) or not np.isfinite(self.box).all() or (self.box[2:] <= 0).any():
            raise ValueError(
                f"{self.name}: the first box must be 4 finite numbers x, y, w, h with w, h > 0, got {box}"
            )
        self.box[2:] = np.maximum(self.box[2:], 2.0)
        self.refining = (
            False  # whether the refiner reads the box reported in this sequence (its first-frame check)
        )
        if self.refiner is not None:
            self.refiner_check, self.code0 = refiner.check(self.refiner, frame, self.box)
            self.refining = self.refiner_check >= self.refiner.check_iou
        self.app = Appearance(keep_shape=self.scale_filter)
        self.app.learn(frame, self.box, 1.0)
        self.scale = ScaleModel(self.box) if self.scale_filter else None
        if self.scale:
            self.scale.learn(frame, self.box, 1.0)
        self.history: list[int] = [STOP] * HISTORY
        if self.mode == "dqn":
            self.net = NumpyQNet(self.weights)  # a fresh copy: online adaptation changes it per sequence
            if self.adapt:
                self.adaptation_accuracy = adapt(self.net, self.app, frame, self.box)
            self.q_state = self.net.initial_state()
        self.lost_frames = 0
        self.lost = False
        self.out = self.box.copy()  # the last box returned
        self.mean_peak: float | None = None  # the filter's peak value while tracking (running mean)
        self.mean_colour: float | None = None  # the colour model's score of the box while tracking
        self.frame_shape = frame.shape[:2]

    def update(self, frame: np.ndarray, on_step=None, on_cues=None) -> tuple[Box, float]:
        """The next box and a confidence in [0, 1] (0: lost). Training hooks: `on_cues(cues, prev_box,
        history)`
        once the frame's cues are computed, `on_step(state, box, action)` at every action."""
        prev = self.box
        if self.lost:
            self.lost_frames += 1
            found = redetect(self.app, frame, self.box, self.lost_frames, self.mean_peak, self.mean_colour)
            if found is None:
                return tuple(float(v) for v in self.out), 0.0
            self.box = self.out = found
        cues = self.app.cues(frame, self.box)
        if on_cues:
            on_cues(cues, prev, list(self.history))
        box = cues.peak.copy()  # the cues' answer; the Q-network moves it (mode "peak": as it stands)
        if self.mode != "peak":
            for step in range(MAX_STEPS):
                obs = state(cues, box, prev, self.history, step)
                if self.mode == "dqn":
                    q, self.q_state = self.net.step(obs, self.q_state)
                    action = int(np.argmax(q))
                else:
                    action = self.policy(obs, box)
                if on_step:
                    on_step(obs, box, action)
                self.history.append(action)
                self.steps_taken += 1
                if action == STOP:
                    break
                box = apply_action(box, action)
            else:
                if on_step:
                    on_step(None, box, STOP)  # the step budget ran out: the box stands
        if self.scale:
            a, b = self.scale.factors_at(frame, box)  # the width and height, from the scale filter
            cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
            box[2:] *= (a, b)
            box[:2] = cx - box[2] / 2, cy - box[3] / 2
        box = out = self._bounded(box)
        if self.refining:
            # the box reported: the refiner's reading of the target's edges around the tracker's own box, from
            # which the tracker goes on (fed back, the refiner shrank the box onto a car's visible part under
            # a
            # tree crown, and re-detection then searched for a car that small)
            out = self._bounded(
                refiner.refine(self.refiner, frame, box, self.code0, refiner.READ_SHIFT, refiner.READ_SIZE)
            )
        peak = cues.norm / self.mean_peak if self.mean_peak else 1.0
        self.lost = cues.psr < LOST_PSR or peak < LOST_PEAK
        self.lost_frames = 0
        if self.lost:  # the box stays where the target was last seen; re-detection searches from there
            return tuple(float(v) for v in self.out), 0.0
        colour = colour_score(cues, box)
        if self.mean_peak is None:
            self.mean_peak, self.mean_colour = cues.norm, colour
        else:
            self.mean_peak = (1 - PEAK_RATE) * self.mean_peak + PEAK_RATE * cues.norm
            self.mean_colour = (1 - PEAK_RATE) * self.mean_colour + PEAK_RATE * colour
        self.app.learn(frame, box, FILTER_RATE)
        if self.scale:
            self.scale.learn(frame, box, SCALE_RATE)
        self.box, self.out = box, out
        confidence = min((cues.psr - LOST_PSR) / (2 * FOUND_PSR), (peak - LOST_PEAK) / (1 - LOST_PEAK))
        return tuple(float(v) for v in out), clamp(float(confidence), 0.0, 1.0)

    def _bounded(self, box: np.ndarray) -> np.ndarray:
        """The box at least 4 pixels and at most the frame in size, its aspect within MAX_ASPECT_CHANGE of the
        first box's, its centre in the frame."""
        box = box.copy()
        h, w = self.frame_shape
        box[2], box[3] = clamp(box[2], 4.0, w), clamp(box[3], 4.0, h)
        ref_aspect = self.app.ref[0] / self.app.ref[1]
        aspect = clamp(box[2] / box[3], ref_aspect / MAX_ASPECT_CHANGE, ref_aspect * MAX_ASPECT_CHANGE)
        area = box[2] * box[3]
        cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
        box[2], box[3] = math.sqrt(area * aspect), math.sqrt(area / aspect)
        box[0], box[1] = cx - box[2] / 2, cy - box[3] / 2
        box[0] = clamp(box[0], -box[2] / 2, w - box[2] / 2)
        box[1] = clamp(box[1], -box[3] / 2, h - box[3] / 2)
        return box
