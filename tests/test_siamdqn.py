"""The project's tracker (agent.siamdqn): NanoTrack's Siamese cue, the Q-network's decisions, its training."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from skytrack.agent import siamdqn
from skytrack.agent.metrics import rect_iou
from skytrack.agent.siamdqn import decisions as d
from skytrack.agent.siamdqn.siamese import SiameseModel, SiameseNet, penalised
from skytrack.agent.trackers import TrackerError, make_tracker


def _scene(n: int = 30, seed: int = 0, gone: range = range(0), jump: int = 0):
    """Frames of a patterned car-sized patch moving over a textured ground; `gone`: frames without it;
    `jump`: pixels it is further right after them."""
    rng = np.random.default_rng(seed)
    ground = cv2.resize(rng.integers(60, 140, (24, 32, 3), dtype=np.uint8), (320, 240))
    patch = np.zeros((20, 32, 3), np.uint8)
    patch[:, :, 2] = 200
    patch[5:15, 4:28] = (30, 220, 240)
    patch[8:12, 10:22] = (250, 250, 250)
    frames, boxes = [], []
    for i in range(n):
        frame = ground.copy()
        x, y = 60 + 4 * i + (jump if len(gone) and i >= gone.stop else 0), 100 + 2 * np.sin(i / 4)
        if i in gone:
            boxes.append((np.nan,) * 4)
        else:
            xi, yi = int(round(x)), int(round(y))
            frame[yi : yi + 20, xi : xi + 32] = patch
            boxes.append((xi, yi, 32, 20))
        frames.append(frame)
    return frames, np.array(boxes, float)


def test_the_siamese_cue_scores_the_target_where_it_is():
    frames, boxes = _scene()
    model = SiameseModel(SiameseNet.shared(), frames[0], boxes[0])
    cues = model.search(frames[3], boxes[0])
    assert cues.score.shape == (16, 16) and cues.boxes.shape == (16, 16, 4)
    pscore, penalty = penalised(cues, boxes[0][2:], 0.04, 0.3)
    best = np.unravel_index(int(np.argmax(pscore)), pscore.shape)
    assert rect_iou(cues.boxes[best][None], boxes[3][None])[0] > 0.6
    assert 0 < penalty.min() <= penalty.max() <= 1.0


@pytest.mark.parametrize("name", ["dqn", "dqn-peak", "dqn-refine", "dqn-peak-refine"])
def test_tracker_follows_a_moving_target(name):
    frames, boxes = _scene()
    tracker = make_tracker(name)
    tracker.init(frames[0], tuple(boxes[0]))
    ious = [rect_iou(np.array([tracker.update(f)[0]]), b[None])[0] for f, b in zip(frames[1:], boxes[1:])]
    assert np.mean(ious) > 0.7, ious


def test_the_opened_head_gives_the_shipped_numbers_and_takes_wider_views():
    import onnxruntime as ort

    from skytrack.agent.siamdqn.siamese import MODEL_DIR

    rng = np.random.default_rng(0)
    template = rng.standard_normal((1, 48, 8, 8)).astype(np.float32)
    search = rng.standard_normal((1, 48, 16, 16)).astype(np.float32)
    shipped = ort.InferenceSession(
        str(MODEL_DIR / "nanotrack_head_sim.onnx"), providers=["CPUExecutionProvider"]
    )
    feeds = {"input1": template, "input2": search}
    for theirs, ours in zip(shipped.run(None, feeds), SiameseNet.shared().head.run(None, feeds)):
        assert np.allclose(theirs, ours, atol=1e-5)
    frames, boxes = _scene()
    model = SiameseModel(SiameseNet.shared(), frames[0], boxes[0])
    wide = model.search(frames[3], boxes[0], instance=511)
    assert wide.score.shape == (32, 32)
    best = np.unravel_index(int(np.argmax(wide.score)), wide.score.shape)
    assert rect_iou(wide.boxes[best][None], boxes[3][None])[0] > 0.6


def test_re_detection_finds_a_target_back_outside_the_normal_view():
    """The target vanishes and comes back 30 px further on than it would be, beyond the normal search view's
    reach: while the tracker keeps (the Q-network's decision; here a scripted one), the wide view finds it."""
    frames, boxes = _scene(30, gone=range(10, 17), jump=30)
    results = {}
    for keeps in (True, False):
        tracker = siamdqn.SiamDqnTracker(
            mode="policy",
            policy=lambda obs, outcomes: (
                d.KEEP if keeps and tracker.frames >= 9 and not tracker.redetections else d.FOLLOW
            ),
        )
        tracker.init(frames[0], tuple(boxes[0]))
        out = [tracker.update(f)[0] for f in frames[1:]]
        results[keeps] = np.mean([rect_iou(np.array([b]), g[None])[0] for b, g in zip(out[20:], boxes[21:])])
        assert tracker.redetections == (1 if keeps else 0)
    assert results[True] > 0.6 and results[False] < 0.3, results


def test_re_detection_does_not_jump_further_than_its_reach(monkeypatch):
    """The target of the test above comes back 2.6 of its sizes from where it was kept. With the reach cut
    to 2 sizes re-detection leaves it (on validation runs, the wrong jumps went 3.5 sizes, onto another car
    while the target was under a tree's crown; the right ones at most 2.3): the reach is what decides."""
    from skytrack.agent.siamdqn import tracker as siam

    frames, boxes = _scene(30, gone=range(10, 17), jump=30)
    found, shipped = {}, siam.JUMP_REACH
    for reach in (shipped, 2.0):
        monkeypatch.setattr(siam, "JUMP_REACH", reach)
        tracker = siamdqn.SiamDqnTracker(
            mode="policy",
            policy=lambda obs, outcomes: (
                d.KEEP if tracker.frames >= 9 and not tracker.redetections else d.FOLLOW
            ),
        )
        tracker.init(frames[0], tuple(boxes[0]))
        for f in frames[1:20]:
            tracker.update(f)
        found[reach] = tracker.redetections
    assert found == {shipped: 1, 2.0: 0}, found


def test_the_usual_size_resists_a_shrinking_box_only_while_re_detection_looks():
    """A box that shrinks while re-detection looks may sit on background: the usual size (re-detection's
    scale) follows it ten times slower; a growing box (an approaching target) is learnt at the full rate."""
    from skytrack.agent.siamdqn.tracker import SIZE_MEMORY, SIZE_MEMORY_SHRINKING, learn_usual_size

    usual = np.array([22.0, 45.0])
    thin, big = np.array([10.0, 45.0]), np.array([40.0, 80.0])
    slow, full = usual + SIZE_MEMORY_SHRINKING * (thin - usual), usual + SIZE_MEMORY * (thin - usual)
    np.testing.assert_allclose(learn_usual_size(usual, thin, unsure=True), slow)
    np.testing.assert_allclose(learn_usual_size(usual, thin, unsure=False), full)
    np.testing.assert_allclose(learn_usual_size(usual, big, unsure=True), usual + SIZE_MEMORY * (big - usual))
    for _ in range(30):  # a second of frames on the thin piece: re-detection's scale stays near the target's
        usual = learn_usual_size(usual, thin, unsure=True)
    assert usual[0] > 20.0


def test_a_recent_look_becomes_re_detections_second_template_only_after_confident_frames():
    """Every RECENT_EVERY frames the tracker takes the target's look; it becomes the recent template once
    RECENT_EVERY more frames have all been confident. A look followed by one unconfident frame (the target
    sliding under a crown) is dropped. The recent template is the target's features in the normal view."""
    from skytrack.agent.siamdqn.tracker import RECENT_EVERY

    frames, boxes = _scene()
    tracker = siamdqn.SiamDqnTracker(mode="peak")
    tracker.init(frames[0], tuple(boxes[0]))

    def frames_of(n: int, confident: bool) -> None:
        for _ in range(n):
            tracker.frames += 1
            tracker._remember(frames[3], boxes[3], confident)

    frames_of(RECENT_EVERY, True)  # a look taken at frame RECENT_EVERY
    assert tracker.recent is None and tracker.pending is not None
    frames_of(RECENT_EVERY, True)  # confirmed: it is the recent template; a new look waits
    first = tracker.recent
    assert first is not None and first.shape == tracker.model.templates[1.0].shape
    np.testing.assert_allclose(first, tracker.model.template(frames[3], boxes[3]))
    frames_of(RECENT_EVERY - 1, True)
    frames_of(1, False)  # the waiting look is dropped; no look is taken on an unconfident frame
    assert tracker.recent is first and tracker.pending is None
    frames_of(RECENT_EVERY, True)  # a look taken again, not yet confirmed
    assert tracker.recent is first and tracker.pending is not None


@pytest.mark.parametrize("seed", [105, 116])
def test_the_pid_through_dqn_finds_the_car_again_after_a_tree_crown(seed):
    """Closed loop, under-trees, validation seeds. 3.5 s in, the car passes under a crown. Seed 105: the box
    slides onto a thin piece of background beside it, confident; re-detection must bring it back to the car.
    Seed 116: re-detection must not jump onto another car 3.5 sizes away while this one is hidden (it did,
    and the camera followed that one). Either way the camera keeps the car in view after the crown."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("pid", "under-trees", seed, 12.0, "dqn")
    after = np.array(trace.in_view)[int(6 * 30) :]  # from 6 s: the crown is behind the car
    assert after.mean() > 0.9, after.mean()


def test_the_residual_through_dqn_finds_a_gusted_car_again_with_its_recent_look():
    """Closed loop, car-gusts, a validation seed. 9 s in the car turns at a corner and drives on under a row
    of crowns, seen in glimpses and no longer as the first frame showed it. With the first template alone
    re-detection caught it only now and then and lost it for good 16 s in; with the recent look (taken as
    it turned) it finds the car again, and the camera keeps it from 15 s on."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("dqn-residual", "car-gusts", 104, 24.0, "dqn")
    times, in_view = np.array(trace.times), np.array(trace.in_view)
    assert in_view[(times > 9.3) & (times < 10.0)].mean() < 0.5  # the loss the test is about
    assert in_view[times > 15.0].mean() > 0.9, in_view[times > 15.0].mean()


def test_state_is_finite_and_of_the_documented_size():
    frames, boxes = _scene()
    seen = []
    tracker = siamdqn.SiamDqnTracker(mode="policy", policy=lambda obs, outcomes: d.FOLLOW)
    tracker.init(frames[0], tuple(boxes[0]))
    for f in frames[1:5]:
        tracker.update(f, on_decision=lambda obs, outcomes, action: seen.append((obs, outcomes())))
    for obs, outcomes in seen:
        assert obs.shape == (siamdqn.STATE_SIZE,) and np.isfinite(obs).all()
        assert outcomes.shape == (siamdqn.N_ACTIONS, 4) and np.isfinite(outcomes).all()
    # keep leaves the box where it was; hold-size keeps its size
    assert np.allclose(seen[0][1][d.KEEP], boxes[0])
    assert np.allclose(seen[0][1][d.HOLD_SIZE][2:], boxes[0][2:])


def test_refine_reports_the_refiners_reading_and_the_tracker_goes_on_from_follows_box():
    """dqn-refine's seventh decision changes only the box reported: the tracker's own box is follow's."""
    frames, boxes = _scene()
    seen = []
    follow = siamdqn.SiamDqnTracker(mode="policy", policy=lambda obs, outcomes: d.FOLLOW, refine=True)
    refine = siamdqn.SiamDqnTracker(mode="policy", policy=lambda obs, outcomes: d.REFINE, refine=True)
    for t in (follow, refine):
        t.init(frames[0], tuple(boxes[0]))
    moved = 0
    for f in frames[1:8]:
        followed, _ = follow.update(f)
        reported, confidence = refine.update(
            f, on_decision=lambda obs, outcomes, action: seen.append((obs, outcomes()))
        )
        assert np.allclose(refine.box, follow.box) and np.allclose(refine.box, followed)
        assert np.allclose(reported, refine.reading) and np.isfinite(reported).all() and confidence > 0
        moved += not np.allclose(reported, followed)
    assert moved > 0  # (the refiner does read other edges than follow's)
    n_actions, state_size = d.sizes(True)
    for obs, outcomes in seen:
        assert obs.shape == (state_size,) and np.isfinite(obs).all()
        assert outcomes.shape == (n_actions, 4) and np.isfinite(outcomes).all()


def test_weights_for_another_state_are_refused_by_name():
    weights = siamdqn.load_weights(siamdqn.WEIGHTS)  # without the refiner's decision
    with pytest.raises(ValueError, match="dqn-refine: these weights read 28 numbers a frame"):
        siamdqn.SiamDqnTracker(weights, refine=True)


def test_keep_reports_the_target_gone_and_leaves_the_box():
    frames, boxes = _scene()
    tracker = siamdqn.SiamDqnTracker(mode="policy", policy=lambda obs, outcomes: d.KEEP)
    tracker.init(frames[0], tuple(boxes[0]))
    box, confidence = tracker.update(frames[1])
    assert confidence == 0.0 and np.allclose(box, boxes[0])
    assert tracker.lost_frames == 1


@pytest.mark.parametrize("name", ["dqn", "dqn-peak"])
def test_confidence_falls_while_the_target_is_gone_and_the_target_is_found_again(name):
    frames, boxes = _scene(36, gone=range(12, 18))
    tracker = make_tracker(name)
    tracker.init(frames[0], tuple(boxes[0]))
    out = [tracker.update(f) for f in frames[1:]]
    confidence = np.array([c for _, c in out])
    gone = np.isnan(boxes[1:, 0])
    assert confidence[gone].max() < 0.5 * confidence[~gone][:10].mean(), confidence
    after = [rect_iou(np.array([b]), g[None])[0] for (b, _), g in zip(out[24:], boxes[25:])]
    assert np.mean(after) > 0.6, after


def test_expert_and_reward():
    ious = np.array([0.5, 0.51, 0.6, 0.1, 0.3, 0.4])
    assert d.expert(ious, True) == d.RESIZE
    assert d.expert(np.array([0.5, 0.51, 0.5, 0.1, 0.3, 0.4]), True) == d.FOLLOW  # 0.01 < the margin
    assert d.expert(ious, False) == d.KEEP
    assert d.reward(ious, d.RESIZE, True) == pytest.approx(1.0) and d.reward(ious, d.SECOND, True) == -1.0
    assert d.reward(ious, d.FOLLOW, True) == 0.0
    assert d.reward(ious, d.KEEP, False) == 1.0 and d.reward(ious, d.FOLLOW, False) == -1.0


def test_bad_frames_and_boxes_are_refused_clearly():
    frames, boxes = _scene(3)
    tracker = make_tracker("dqn-peak")
    with pytest.raises(ValueError, match="first box"):
        tracker.init(frames[0], (np.nan, 0, 10, 10))
    with pytest.raises(ValueError, match="H x W x 3"):
        tracker.init(frames[0][:, :, 0], tuple(boxes[0]))
    tracker.init(frames[0], tuple(boxes[0]))
    with pytest.raises(ValueError, match="H x W x 3"):
        tracker.update(np.zeros((240, 320, 4), np.uint8))


def test_missing_model_files_say_where_they_belong(tmp_path):
    with pytest.raises(siamdqn.SiameseError, match="nanotrack_backbone_sim.onnx"):
        SiameseNet(tmp_path)
    (tmp_path / "nanotrack_backbone_sim.onnx").write_bytes(b"not a model")
    (tmp_path / "nanotrack_head_sim.onnx").write_bytes(b"not a model")
    with pytest.raises(siamdqn.SiameseError, match="cannot load"):
        SiameseNet(tmp_path)


def test_missing_weights_say_how_to_make_them(monkeypatch, tmp_path):
    monkeypatch.setattr(siamdqn, "WEIGHTS", tmp_path / "none.npz")
    with pytest.raises(TrackerError, match="train"):
        make_tracker("dqn")


def _write_clip(folder, frames, boxes):
    (folder / "img").mkdir(parents=True)
    for i, f in enumerate(frames, 1):
        cv2.imwrite(str(folder / "img" / f"{i:04d}.jpg"), f)
    (folder / "groundtruth_rect.txt").write_text("\n".join(",".join(f"{v:.0f}" for v in b) for b in boxes))


def test_training_reads_real_clips_and_is_deterministic(tmp_path):
    from skytrack.training.config import SiamTrackerArgs
    from skytrack.training.siam_tracker import train

    frames, boxes = _scene(16)
    _write_clip(tmp_path / "clips" / "patch", frames, boxes)
    tiny = dict(
        data=tmp_path / "clips", sim_sequences=1, frames=8, epochs=2, rl_passes=1, val_sequences=1, threads=1
    )
    reports = [
        train(SiamTrackerArgs(**tiny, out=tmp_path / k / "siam_dqn.npz"), progress=lambda _: None)
        for k in "ab"
    ]
    assert reports[0]["dqn"]["steps"] > 0
    for name in ("siam_dqn.npz", "siam_dqn_pretrained.npz"):
        wa = siamdqn.load_weights(tmp_path / "a" / name)
        wb = siamdqn.load_weights(tmp_path / "b" / name)
        assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    report = json.loads((tmp_path / "a" / "siam_dqn.json").read_text())
    assert report["args"]["data"] == str(tmp_path / "clips")
    tracker = siamdqn.SiamDqnTracker(siamdqn.load_weights(tmp_path / "a" / "siam_dqn.npz"))
    tracker.init(frames[0], tuple(boxes[0]))
    assert np.isfinite(tracker.update(frames[1])[0]).all()


def test_training_with_the_refiners_decision_gives_weights_dqn_refine_runs(tmp_path):
    from skytrack.training.config import SiamTrackerArgs
    from skytrack.training.siam_tracker import train

    frames, boxes = _scene(12)
    _write_clip(tmp_path / "clips" / "patch", frames, boxes)
    args = SiamTrackerArgs(
        data=tmp_path / "clips", sim_sequences=1, frames=8, epochs=1, rl_passes=1, val_sequences=1, threads=1,
        refine=True, out=tmp_path / "siam_dqn_refine.npz",
    )  # fmt: skip
    report = train(args, progress=lambda _: None)
    assert set(report["validation"]) == {"peak", "peak-refine", "pretrained", "dqn"}
    weights = siamdqn.load_weights(tmp_path / "siam_dqn_refine.npz")
    assert weights["head.2.weight"].shape[0] == len(d.REFINE_ACTIONS)
    tracker = siamdqn.SiamDqnTracker(weights, refine=True)
    tracker.init(frames[0], tuple(boxes[0]))
    assert np.isfinite(tracker.update(frames[1])[0]).all()


def test_training_names_a_broken_clip_folder(tmp_path):
    from skytrack.agent.datasets import DatasetError
    from skytrack.training.config import SiamTrackerArgs
    from skytrack.training.siam_tracker import train

    (tmp_path / "clips" / "broken" / "img").mkdir(parents=True)
    with pytest.raises(DatasetError, match="broken"):
        train(SiamTrackerArgs(data=tmp_path / "clips", sim_sequences=0), progress=lambda _: None)
