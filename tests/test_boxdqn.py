"""The box-action DQN tracker: actions, expert labels, state, inference, tracking, training."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch

from skytrack.agent import boxdqn
from skytrack.agent.boxdqn import expert_action
from skytrack.agent.datasets import load_sequences
from skytrack.agent.evaluation import run_sequence
from skytrack.agent.qnet import RecurrentQNetwork
from skytrack.agent.trackers import make_tracker
from skytrack.training.tracker import TrackerArgs, train


def test_actions_move_by_fractions_of_the_box_and_scale_about_its_centre():
    box = np.array([100.0, 50.0, 40.0, 20.0])
    a = boxdqn.ACTIONS.index
    assert np.allclose(boxdqn.apply_action(box, a("left")), [98, 50, 40, 20])
    assert np.allclose(boxdqn.apply_action(box, a("right2")), [104, 50, 40, 20])
    assert np.allclose(boxdqn.apply_action(box, a("down")), [100, 51, 40, 20])
    assert np.allclose(boxdqn.apply_action(box, a("stop")), box)
    bigger = boxdqn.apply_action(box, a("bigger"))
    assert np.allclose(bigger[2:], [42, 21]) and np.allclose(bigger[:2] + bigger[2:] / 2, [120, 60])
    assert np.allclose(boxdqn.apply_actions(box)[a("up2")], boxdqn.apply_action(box, a("up2")))
    assert boxdqn.N_ACTIONS == 11


@pytest.mark.parametrize(
    "gt, expected",
    [
        ((100, 50, 40, 20), "stop"),
        ((106, 50, 40, 20), "right2"),
        ((101.5, 50, 40, 20), "right"),
        ((100, 46, 40, 20), "up2"),
        ((99, 49.5, 42, 21), "bigger"),
    ],
)
def test_expert_picks_the_action_with_the_best_overlap(gt, expected):
    assert boxdqn.ACTIONS[expert_action(np.array([100.0, 50.0, 40.0, 20.0]), np.array(gt, float))] == expected


def test_numpy_inference_matches_the_torch_network():
    torch.manual_seed(0)
    net = RecurrentQNetwork(boxdqn.STATE_SIZE, boxdqn.N_ACTIONS)
    obs = torch.randn(1, 7, boxdqn.STATE_SIZE)
    with torch.no_grad():
        q, _ = net(obs)
    npnet = boxdqn.NumpyQNet({k: v.numpy() for k, v in net.state_dict().items()})
    hc = npnet.initial_state()
    for t in range(7):
        q_np, hc = npnet.step(obs[0, t].numpy(), hc)
        assert np.allclose(q_np, q[0, t].numpy(), atol=1e-5)


def _moving_target_frames(n=40, hide=()):
    """A textured 30x40 target moving on a noisy textured background; hidden (covered) in the frames
    `hide`."""
    rng = np.random.default_rng(0)
    background = cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (7, 7), 2)
    target = rng.integers(0, 255, (40, 30, 3), dtype=np.uint8)
    target[::6] = (20, 20, 230)
    frames, boxes = [], []
    for i in range(n):
        x, y = 60 + 3 * i + 10 * math.sin(i / 5), 80 + 15 * math.sin(i / 8)
        img = background.copy()
        if i not in hide:
            xi, yi = int(round(x)), int(round(y))
            img[yi : yi + 40, xi : xi + 30] = target
        frames.append(img)
        boxes.append((round(x), round(y), 30, 40))
    return frames, np.array(boxes, float)


@pytest.mark.parametrize("name", ["cf-dqn", "cf-dqn-peak"])
def test_tracker_follows_a_moving_target(name):
    frames, boxes = _moving_target_frames()
    tracker = make_tracker(name)
    tracker.init(frames[0], tuple(boxes[0]))
    ious = []
    for img, gt in zip(frames[1:], boxes[1:]):
        box, conf = tracker.update(img)
        assert len(box) == 4 and all(math.isfinite(v) for v in box) and 0.0 <= conf <= 1.0
        ious.append(boxdqn_iou(box, gt))
    assert np.mean(ious) > 0.6, ious


def boxdqn_iou(a, b):
    from skytrack.agent.metrics import rect_iou

    return float(rect_iou(np.array([a]), np.array([b]))[0])


def test_the_filter_answers_to_the_target_not_to_the_window_around_it():
    """Learnt from the whole window, the filter also matched the background at its old place (0.40 of the
    target's response with the target gone), which held the box on a kerb while a person walked on."""
    rng = np.random.default_rng(0)
    background = cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (7, 7), 2)
    target = rng.integers(0, 255, (40, 30, 3), dtype=np.uint8)
    frame, moved = background.copy(), background.copy()
    frame[100:140, 150:180] = target
    moved[100:140, 140:170] = target
    box = np.array([150, 100, 30, 40], float)
    app = boxdqn.Appearance()
    app.learn(frame, box, 1.0)
    with_target = app.cues(frame, box).norm
    assert app.cues(background, box).norm < 0.25 * with_target
    assert abs(app.cues(moved, box).peak[0] - 140) < 1.0  # the target, 10 px on, against the same background


def _stretching_target_frames(n=25, grow=1.04):
    """A car-like target (a body, an outline, a window) whose width grows by `grow` per frame while its
    height stays (a car turning) on a noisy road."""
    rng = np.random.default_rng(1)
    background = cv2.GaussianBlur(rng.integers(90, 140, (240, 320, 3), dtype=np.uint8), (5, 5), 1)
    texture = np.full((40, 30, 3), (40, 160, 220), np.uint8)
    cv2.rectangle(texture, (0, 0), (29, 39), (20, 20, 20), 2)
    cv2.rectangle(texture, (7, 8), (22, 17), (90, 60, 30), -1)
    frames, boxes = [], []
    for i in range(n):
        w = 30 * grow**i
        img = background.copy()
        x0 = int(round(160 - w / 2))
        img[100:140, x0 : x0 + int(round(w))] = cv2.resize(
            texture, (int(round(w)), 40), interpolation=cv2.INTER_LINEAR
        )
        frames.append(img)
        boxes.append((x0, 100, round(w), 40))
    return frames, np.array(boxes, float)


def test_scale_filter_answers_the_factor_per_axis():
    frames, boxes = _stretching_target_frames(2, grow=1.12)
    scale = boxdqn.ScaleModel(boxes[0])
    scale.learn(frames[0], boxes[0], 1.0)
    a, b = scale.factors_at(frames[0], boxes[0])
    assert abs(a - 1) < 0.02 and abs(b - 1) < 0.02  # the learnt frame: no change
    a, b = scale.factors_at(frames[1], boxes[0])
    assert 1.03 < a < 1.17 and abs(b - 1) < 0.02, (a, b)  # 12 % wider, as high: wider (DSST's answer
    #                                                        lags a fast change: about half of it per frame)


@pytest.mark.parametrize("name", ["cf-dqn-scale", "cf-dqn-peak-scale"])
def test_box_follows_a_target_whose_aspect_changes(name):
    """ADNet's scale actions keep the aspect; the scale filter lets the box widen with the target (here
    by 60 % in 12 frames; stretched further, past 1.5 times in width, the box falls behind: the filter's
    template, learnt slowly, no longer matches the stretched target)."""
    frames, boxes = _stretching_target_frames(13)
    tracker = make_tracker(name)
    tracker.init(frames[0], tuple(boxes[0]))
    for img in frames[1:]:
        box, conf = tracker.update(img)
    assert conf > 0.0
    assert boxdqn_iou(box, boxes[-1]) > 0.7, (box, boxes[-1])
    assert (
        box[2] / box[3] > 1.2 * boxes[0][2] / boxes[0][3]
    )  # the first aspect was 0.75; the target ends at 1.2


def test_lost_target_is_reported_and_found_again():
    hide = set(range(20, 26))
    frames, boxes = _moving_target_frames(40, hide)
    tracker = make_tracker("cf-dqn")
    tracker.init(frames[0], tuple(boxes[0]))
    confs, ious = [], []
    for img, gt in zip(frames[1:], boxes[1:]):
        box, conf = tracker.update(img)
        confs.append(conf)
        ious.append(boxdqn_iou(box, gt))
    assert min(confs[19:25]) == 0.0  # the filter's peak vanished: lost
    assert np.mean(ious[30:]) > 0.5  # re-detected after the target came back, further on
    assert min(confs[30:]) > 0.0


def test_state_is_finite_and_of_the_documented_size():
    frames, boxes = _moving_target_frames(3)
    app = boxdqn.Appearance()
    app.learn(frames[0], boxes[0], 1.0)
    cues = app.cues(frames[1], boxes[0])
    s = boxdqn.state(cues, boxes[0], boxes[0], [boxdqn.STOP] * 3, 0)
    assert s.shape == (boxdqn.STATE_SIZE,) and np.isfinite(s).all()


def test_missing_weights_say_how_to_make_them(tmp_path):
    with pytest.raises(FileNotFoundError, match="train-tracker"):
        boxdqn.load_weights(tmp_path / "none.npz")


TINY = dict(
    pretrain_sequences=2,
    rl_sequences=2,
    test_sequences=1,
    frames=20,
    epochs=2,
    learning_starts=4,
    train_frequency=2,
    batch=4,
    window=8,
    threads=1,
)


def test_training_smoke_and_determinism(tmp_path):
    a = train(TrackerArgs(**TINY, out=tmp_path / "a" / "tracker_dqn.npz"), progress=lambda _: None)
    train(TrackerArgs(**TINY, out=tmp_path / "b" / "tracker_dqn.npz"), progress=lambda _: None)
    assert a["dqn"]["updates"] > 0
    for name in ("tracker_dqn.npz", "tracker_dqn_pretrained.npz"):
        wa, wb = boxdqn.load_weights(tmp_path / "a" / name), boxdqn.load_weights(tmp_path / "b" / name)
        assert wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k]) for k in wa)
    report = json.loads((tmp_path / "a" / "tracker_dqn.json").read_text())
    assert set(report["held_out"]) == {"dqn", "dqn-peak", "dqn-pretrained"}
    tracker = boxdqn.DqnTracker(boxdqn.load_weights(tmp_path / "a" / "tracker_dqn.npz"))
    frames, boxes = _moving_target_frames(5)
    tracker.init(frames[0], tuple(boxes[0]))
    assert len(tracker.update(frames[1])[0]) == 4


def test_make_sequences_writes_an_otb_folder_that_evaluates(tmp_path):
    from typer.testing import CliRunner

    from skytrack.cli import app

    result = CliRunner().invoke(
        app, ["make-sequences", str(tmp_path / "sim"), "--count", "2", "--frames", "8"]
    )
    assert result.exit_code == 0, result.output
    seqs = load_sequences(tmp_path / "sim")
    assert len(seqs) == 2 and all(len(s.frames) == 8 for s in seqs)
    assert not np.isnan(seqs[0].groundtruth[0]).any()
    r = run_sequence(make_tracker("cf-dqn"), seqs[0])
    assert r.frames == 8


def test_margin_loss_is_zero_only_when_the_expert_leads_by_the_margin():
    from skytrack.training.dqn import MARGIN, margin_loss

    class Fixed(torch.nn.Module):
        def __init__(self, q):
            super().__init__()
            self.q = q

        def forward(self, obs):
            return self.q, None

    q = torch.zeros(1, 2, boxdqn.N_ACTIONS)
    q[0, 0, 3] = MARGIN  # expert 3 leads by exactly the margin: no loss
    q[0, 1, 5] = 0.3  # expert 0 trails action 5 by 0.3: loss 0.3 + margin
    batch = {
        "obs": np.zeros((1, 2, 1), np.float32),
        "labels": np.array([[3, 0]]),
        "mask": np.ones((1, 2), np.float32),
    }
    assert float(margin_loss(Fixed(q), batch)) == pytest.approx((0.0 + 0.3 + MARGIN) / 2)
    batch["labels"] = np.array([[3, -1]])  # unknown expert: left out
    assert float(margin_loss(Fixed(q), batch)) == pytest.approx(0.0)


def test_q_learning_from_pretrained_weights(tmp_path):
    first = tmp_path / "a" / "tracker_dqn.npz"
    train(TrackerArgs(**TINY, out=first), progress=lambda _: None)
    again = tmp_path / "b" / "tracker_dqn.npz"
    report = train(
        TrackerArgs(**TINY, out=again, pretrained=first.with_name("tracker_dqn_pretrained.npz")),
        progress=lambda _: None,
    )
    assert report["pretrain"]["from"].endswith("tracker_dqn_pretrained.npz")
    wa, wb = boxdqn.load_weights(first), boxdqn.load_weights(again)
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)  # the Q-learning phase repeats exactly


def test_rendered_sequences_are_labelled_distinct_and_seeded():
    from skytrack.training.tracker import SequenceMaker

    a, b = SequenceMaker(3), SequenceMaker(3)
    first, second = a.sequence(4), a.sequence(4)
    again = b.sequence(4)
    assert first.name != second.name and not np.array_equal(first.images[0], second.images[0])
    assert np.array_equal(first.images[3], again.images[3]) and np.array_equal(
        first.groundtruth, again.groundtruth, equal_nan=True
    )
    x, y, w, h = first.groundtruth[0]
    assert w >= 8 and h >= 8 and 0 <= x + w / 2 <= 640 and 0 <= y + h / 2 <= 480


def test_loose_annotation_grows_boxes_about_the_same_centre():
    from skytrack.training.tracker import SequenceMaker

    tight, loose = SequenceMaker(5, loose=1.0).sequence(4), SequenceMaker(5, loose=1.4).sequence(4)
    assert np.array_equal(tight.images[2], loose.images[2])  # the same frames, only the boxes differ
    t, g = tight.groundtruth, loose.groundtruth
    ok = np.isfinite(t).all(1)
    assert np.allclose(t[ok, :2] + t[ok, 2:] / 2, g[ok, :2] + g[ok, 2:] / 2)
    factor = g[ok, 2:] / t[ok, 2:]
    assert (
        (factor >= 1.0).all() and (factor <= 1.4).all() and np.allclose(factor, factor[0])
    )  # one style a sequence


@pytest.mark.parametrize(
    "box", [(float("nan"), 10, 20, 20), (10, 10, 0, 20), (10, 10, 20, float("inf")), (1, 2, 3)]
)
def test_bad_first_box_is_refused_clearly(box):
    tracker = make_tracker("cf-dqn")
    with pytest.raises(ValueError, match="first box"):
        tracker.init(np.zeros((240, 320, 3), np.uint8), box)
