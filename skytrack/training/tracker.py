"""Train the box-action tracker (agent.boxdqn) on sequences the simulator renders.

Sequences: a moving car or pedestrian in a crowded built-in city (other cars,
pedestrians and parked cars around it), seen at 10 frames a second from a
camera that follows it loosely (it drifts, climbs, sinks and turns, so the
target moves, shrinks and grows in the image), each degraded the way a real
camera and link would (resolution, blur, contrast, noise, JPEG: drawn per
sequence), labelled by the renderer's ground truth (NaN while less than a
quarter of the target is visible). The renderer's boxes are tight; people
annotating benchmarks draw them looser, each sequence in its own style.
`loose` grows each training sequence's boxes by its own factor (1 to `loose`,
per axis; `make-sequences` writes its test sets with 1.4). Trained on tight
boxes, the network shrinks boxes with background in them (test boxes 1.3
times the truth: AUC 0.704 against the filter's own 0.756, boxes a median 0.92
times the annotation's size); trained with loose 1.4, it gains a little on the
benchmark sequences (AUC 0.444 against 0.436) and on the simulator's (0.737
against 0.717) but keeps the car in view less in closed-loop flight (PID 92.2 %
against 98.4 %, most of it under trees), so the shipped weights are the tight
ones and loose defaults to 1.

1. Supervised pretraining (ADNet's): the tracker runs over training sequences
   with a mix of the expert's and random actions; every state is labelled with
   the action whose box overlaps the ground truth most (stop when none improves
   it), and the Q-network learns those labels as a classifier (cross-entropy
   on its Q values), over windows of consecutive steps.
2. Deep Q-learning: the tracker runs with the network's epsilon-greedy actions;
   reward +1 / -1 for a move that raises / lowers the overlap with the ground
   truth, and for stop +1 when the box overlaps it by more than 0.7, else -1
   (clipped to [-1, 1] in the replay memory); replay memory of sequences,
   a target network synced every `target_sync` updates, Double DQN; as in DQfD,
   a large-margin loss keeps the expert's action ahead where the simulator
   knows it (without it, the TD loss overwrote the pretrained policy: the
   mean IoU along the training sequences fell from 0.77 to 0.45).

Held-out sequences (other seeds) give the success-curve AUC after each phase.

    skytrack train-cf-tracker    # about 15 minutes on 2 cores; writes agent/weights/tracker_dqn*.npz
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from skytrack.agent import boxdqn
from skytrack.agent.boxdqn import expert_action
from skytrack.agent.evaluation import aggregate, run_sequence
from skytrack.agent.metrics import rect_iou
from skytrack.sim.camera import CameraPose, Renderer, camera_rotation
from skytrack.sim.world import World
from skytrack.training.config import TrackerArgs

FPS = 10.0
VISIBLE = 0.25
# annotation style of `make-sequences`: a sequence's boxes are the tight truth grown by 1..LOOSE per axis
LOOSE = 1.4


@dataclass
class RenderedSequence:
    """A sequence in memory, with the attributes agent.evaluation reads from an on-disk one."""

    name: str
    images: list[np.ndarray]
    groundtruth: np.ndarray

    @property
    def frames(self) -> list[np.ndarray]:
        return self.images

    def image(self, i: int) -> np.ndarray:
        return self.images[i]


class SequenceMaker:
    """Random labelled sequences; the same seed gives the same sequences."""

    def __init__(self, seed: int, loose: float = LOOSE) -> None:
        from skytrack.training.detector import SCENE_SCENARIOS, SceneMaker

        self.loose = loose
        self.rng = np.random.default_rng(seed)
        self.scenes = SceneMaker(seed)  # its crowded cities
        self.names = list(SCENE_SCENARIOS)
        self._renderers: dict[str, Renderer] = {}
        self.made = 0

    def sequence(self, frames: int = 60) -> RenderedSequence:
        while True:
            seq = self._try(frames)
            if seq is not None:
                self.made += 1
                return seq

    def _try(self, n_frames: int) -> RenderedSequence | None:
        rng = self.rng
        name = self.names[rng.integers(len(self.names))]
        scenario = self.scenes.crowded_scenario(name)
        world = World(scenario, episode_seed=int(rng.integers(1 << 30)))
        if name not in self._renderers:
            self._renderers[name] = Renderer(world.city, scenario.lighting, scenario.camera, scenario.seed)
        renderer = self._renderers[name]
        for _ in range(int(rng.integers(5, 40))):
            world.step(1 / FPS)
        movers = [t for t in world.targets if not t.spec.id.startswith("parked")]
        target = movers[rng.integers(len(movers))]
        tid = target.spec.id
        altitude = float(rng.uniform(10, 40) if tid.startswith("car") else rng.uniform(8, 25))
        pitch = -math.radians(float(rng.uniform(30, 85)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        state = target.state
        aim = np.array([state.north, state.east]) + rng.normal(0, 2.0, 2)
        drift = np.zeros(2)
        follow = float(rng.uniform(0.05, 0.5))  # how tightly the camera follows the target, per frame
        degrade = Degradation.random(rng)
        loose = rng.uniform(1.0, self.loose, 2)  # this sequence's annotation style, per axis
        images, boxes = [], []
        for i in range(n_frames):
            if i:
                world.step(1 / FPS)
                state = target.state
                drift = 0.9 * drift + rng.normal(0, 1.0, 2)
                aim += follow * (np.array([state.north, state.east]) + drift - aim)
                altitude = float(np.clip(altitude + rng.normal(0, 0.4), 6, 50))
                yaw += float(rng.normal(0, 0.04))
                pitch = float(np.clip(pitch + rng.normal(0, 0.015), -math.pi / 2, -math.radians(25)))
            ahead = min(altitude / math.tan(-pitch), 80.0)
            pos = np.array([aim[0] - ahead * math.cos(yaw), aim[1] - ahead * math.sin(yaw), -altitude])
            image, truths = renderer.render(
                CameraPose(pos, camera_rotation(pitch, yaw), pitch, yaw), world.target_states()
            )
            truth = next(t for t in truths if t.id == tid)
            ok = truth.box is not None and truth.visible_fraction >= VISIBLE and min(truth.box[2:]) >= 3
            if i == 0 and not (ok and truth.visible_fraction >= 0.7 and min(truth.box[2:]) >= 8):
                return None  # the first frame must show the target well: it initialises the tracker
            images.append(degrade(image, rng))
            if ok:
                x, y, w, h = truth.box
                cx, cy = x + w / 2, y + h / 2
                boxes.append((cx - w * loose[0] / 2, cy - h * loose[1] / 2, w * loose[0], h * loose[1]))
            else:
                boxes.append((np.nan,) * 4)
        return RenderedSequence(f"sim-{name}-{tid}-{self.made:04d}", images, np.array(boxes, float))


@dataclass
class Degradation:
    """What a real camera and its video link do to frames, drawn once per sequence: lower resolution,
    defocus, contrast and brightness, sensor noise, JPEG compression."""

    downscale: float
    blur_sigma: float
    contrast: float
    brightness: float
    noise: float
    jpeg_quality: int

    @classmethod
    def random(cls, rng: np.random.Generator) -> Degradation:
        return cls(
            float(rng.uniform(0.5, 1.0)),
            float(rng.uniform(0.0, 1.5)),
            float(rng.uniform(0.7, 1.3)),
            float(rng.uniform(-25, 25)),
            float(rng.uniform(0, 8)),
            int(rng.integers(35, 95)),
        )

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        import cv2

        h, w = image.shape[:2]
        if self.downscale < 0.95:
            small = cv2.resize(
                image, (int(w * self.downscale), int(h * self.downscale)), interpolation=cv2.INTER_AREA
            )
            image = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        if self.blur_sigma > 0.3:
            image = cv2.GaussianBlur(image, (0, 0), self.blur_sigma)
        img = image.astype(np.float32) * self.contrast + (self.brightness + 128 * (1 - self.contrast))
        img += rng.normal(0, self.noise, img.shape).astype(np.float32)
        image = np.clip(img, 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def _iou(box: np.ndarray, gt: np.ndarray) -> float:
    return float(rect_iou(box[None], gt[None])[0])


def evaluate_sim(weights_or_mode, sequences: list[RenderedSequence]) -> dict:
    """Success AUC etc. of the tracker (weights: dqn; "peak": the ablation) on rendered sequences."""
    if isinstance(weights_or_mode, str):
        tracker = boxdqn.DqnTracker(mode=weights_or_mode)
    else:
        tracker = boxdqn.DqnTracker(weights_or_mode)
    results = [run_sequence(tracker, s) for s in sequences]
    report = aggregate(results)
    return {k: report[k] for k in ("auc", "precision20", "mean_iou", "fps")}


def collect(
    maker: SequenceMaker,
    n: int,
    frames: int,
    expert_mix: float,
    extra: int,
    rng: np.random.Generator,
    progress,
):
    """States and expert labels. Along the tracker's own path through each sequence (actions: the expert's
    with probability `expert_mix`, else random): one stream per sequence. And per frame, `extra` short
    rollouts from the filter's peak moved and scaled at random (the same mix of actions, no model update):
    one stream each, listed per sequence. A stream is (obs (T, S), labels (T,), mask (T,)); mask 0 where the
    target is not visible."""
    streams, short = [], []

    def act(box, gt):
        if np.isnan(gt).any():
            return boxdqn.STOP
        return expert_action(box, gt) if rng.random() < expert_mix else int(rng.integers(boxdqn.N_ACTIONS))

    for k in range(n):
        seq = maker.sequence(frames)
        now = {"gt": seq.groundtruth[0]}
        obs_l, lab_l, mask_l = [], [], []
        short.append([])

        def on_step(obs, box, action):
            if obs is None:
                return
            gt = now["gt"]
            valid = not np.isnan(gt).any()
            obs_l.append(obs)
            lab_l.append(expert_action(box, gt) if valid else boxdqn.STOP)
            mask_l.append(float(valid))

        def on_cues(cues, prev, history):
            gt = now["gt"]
            if np.isnan(gt).any():
                return
            for _ in range(extra):
                box = cues.peak.copy()
                f = math.exp(rng.normal(0, 0.06))
                box[:2] += rng.normal(0, 0.08, 2) * box[2:] + box[2:] * (1 - f) / 2
                box[2:] *= f
                hist, o, lab = list(history), [], []
                for step in range(boxdqn.MAX_STEPS):
                    o.append(boxdqn.state(cues, box, prev, hist, step))
                    lab.append(expert_action(box, gt))
                    a = act(box, gt)
                    hist.append(a)
                    if a == boxdqn.STOP:
                        break
                    box = boxdqn.apply_action(box, a)
                short[-1].append(
                    (np.array(o, np.float32), np.array(lab, np.int64), np.ones(len(o), np.float32))
                )

        tracker = boxdqn.DqnTracker(mode="policy", policy=lambda obs, box: act(box, now["gt"]))
        tracker.init(seq.image(0), tuple(seq.groundtruth[0]))
        for i in range(1, len(seq.frames)):
            now["gt"] = seq.groundtruth[i]
            tracker.update(seq.image(i), on_step=on_step, on_cues=on_cues if extra else None)
        streams.append((np.array(obs_l, np.float32), np.array(lab_l, np.int64), np.array(mask_l, np.float32)))
        if (k + 1) % 20 == 0:
            progress(f"collected {k + 1}/{n} sequences ({_count(streams, short)} states)")
    return streams, short


def _count(streams, short) -> int:
    return sum(len(s[0]) for s in streams) + sum(len(s[0]) for per in short for s in per)


def _windows(streams, window: int):
    obs, lab, mask = [], [], []
    for o, labels, m in streams:
        for start in range(0, max(1, len(o) - window + 1), window // 2):
            sl = slice(start, start + window)
            pad = window - len(o[sl])
            obs.append(np.pad(o[sl], ((0, pad), (0, 0))))
            lab.append(np.pad(labels[sl], (0, pad)))
            mask.append(np.pad(m[sl], (0, pad)))
    return np.stack(obs), np.stack(lab), np.stack(mask)


def pretrain(net, streams, short, args: TrackerArgs, rng: np.random.Generator, progress) -> dict:
    """Cross-entropy on the expert's actions over windows of the long streams and over the short ones.
    A tenth of the sequences is held out; the epoch with the best held-out accuracy is kept."""
    import copy

    import torch
    import torch.nn.functional as F

    n_val = max(1, len(streams) // 10)
    flat = [[s for per in part for s in per] for part in (short[n_val:], short[:n_val])]
    sets = {
        "train": [_windows(streams[n_val:], args.window)]
        + ([_windows(flat[0], boxdqn.MAX_STEPS)] if flat[0] else []),
        "val": [_windows(streams[:n_val], args.window)]
        + ([_windows(flat[1], boxdqn.MAX_STEPS)] if flat[1] else []),
    }
    sets = {k: [tuple(torch.from_numpy(a) for a in part) for part in v] for k, v in sets.items()}
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-3)

    def run(part, idx, train: bool):
        obs, lab, mask = (t[idx] for t in part)
        q, _ = net(obs)
        ce = F.cross_entropy(q.reshape(-1, boxdqn.N_ACTIONS), lab.reshape(-1), reduction="none")
        m = mask.reshape(-1)
        loss = (ce * m).sum() / m.sum().clamp(min=1)
        if train:
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
        hits = float(((q.argmax(2).reshape(-1) == lab.reshape(-1)).float() * m).sum())
        return float(loss.detach()) * float(m.sum()), hits, float(m.sum())

    history = {"loss": [], "accuracy": [], "val_accuracy": []}
    best, best_state = -1.0, copy.deepcopy(net.state_dict())
    for epoch in range(args.epochs):
        total = hits = count = 0.0
        batches = [
            (p, idx)
            for p in sets["train"]
            for idx in np.array_split(rng.permutation(len(p[0])), max(1, len(p[0]) // args.batch))
        ]
        for j in rng.permutation(len(batches)):
            part, idx = batches[j]
            loss, h, c = run(part, torch.from_numpy(idx), True)
            total, hits, count = total + loss, hits + h, count + c
        with torch.no_grad():
            vh = vc = 0.0
            for part in sets["val"]:
                _, h, c = run(part, torch.arange(len(part[0])), False)
                vh, vc = vh + h, vc + c
        val = vh / max(vc, 1)
        history["loss"].append(total / max(count, 1))
        history["accuracy"].append(hits / max(count, 1))
        history["val_accuracy"].append(val)
        if val > best:
            best, best_state = val, copy.deepcopy(net.state_dict())
        if (epoch + 1) % 5 == 0 or epoch + 1 == args.epochs:
            progress(
                f"pretrain epoch {epoch + 1}/{args.epochs}: loss {history['loss'][-1]:.3f}, expert's action "
                f"{history['accuracy'][-1]:.1%} (held out {val:.1%})"
            )
    net.load_state_dict(best_state)
    history["best_val_accuracy"] = best
    return history


def reinforce(net, maker: SequenceMaker, args: TrackerArgs, rng: np.random.Generator, progress) -> dict:
    """Deep Q-learning over rendered sequences, starting from the pretrained network."""
    import copy

    import torch

    from skytrack.agent.replay import SequenceReplayMemory
    from skytrack.training.actor import linear_schedule
    from skytrack.training.dqn import learn_step

    target = copy.deepcopy(net)
    opt = torch.optim.Adam(net.parameters(), lr=args.rl_lr)
    memory = SequenceReplayMemory(args.buffer, boxdqn.STATE_SIZE, 16, 1, seed=args.seed)
    steps = updates = 0
    losses, rewards, ious = [], [], []
    for k in range(args.rl_sequences):
        seq = maker.sequence(args.frames)
        epsilon = linear_schedule(args.start_e, args.end_e, args.rl_sequences, k)
        ctx = {"gt": seq.groundtruth[0], "hc": net.initial_state(1), "pending": None}

        def policy(obs, box):
            with torch.no_grad():
                q, ctx["hc"] = net(torch.from_numpy(obs)[None, None], ctx["hc"])
            if rng.random() < epsilon:
                return int(rng.integers(boxdqn.N_ACTIONS))
            return int(q[0, 0].argmax())

        def on_step(obs, box, action):
            nonlocal steps, updates
            if obs is None:
                return
            if ctx["pending"] is not None:
                p_obs, p_action, p_reward, p_label = ctx["pending"]
                memory.add(0, p_obs, p_action, p_reward, obs, False, False, p_label)
                steps += 1
                if steps > max(args.learning_starts, memory.seq_len) and steps % args.train_frequency == 0:
                    batch = memory.sample(args.batch)
                    loss, _ = learn_step(
                        net, target, opt, batch, args.gamma, args.double, args.expert_margin_weight
                    )
                    losses.append(loss)
                    updates += 1
                    if updates % args.target_sync == 0:
                        target.load_state_dict(net.state_dict())
            gt = ctx["gt"]
            if np.isnan(gt).any():
                reward = 0.0
            elif action == boxdqn.STOP:
                reward = 1.0 if _iou(box, gt) > 0.7 else -1.0
            else:
                reward = float(np.sign(_iou(boxdqn.apply_action(box, action), gt) - _iou(box, gt)))
            rewards.append(reward)
            ctx["pending"] = (obs, action, reward, expert_action(box, gt) if not np.isnan(gt).any() else -1)

        tracker = boxdqn.DqnTracker(mode="policy", policy=policy)
        tracker.init(seq.image(0), tuple(seq.groundtruth[0]))
        boxes = []
        for i in range(1, len(seq.frames)):
            ctx["gt"] = seq.groundtruth[i]
            box, _ = tracker.update(seq.image(i), on_step=on_step)
            boxes.append(box)
        if ctx["pending"] is not None:
            p_obs, p_action, p_reward, p_label = ctx["pending"]
            memory.add(0, p_obs, p_action, p_reward, p_obs, True, True, p_label)
        valid = ~np.isnan(seq.groundtruth[1:]).any(axis=1)
        if valid.any():
            ious.append(float(rect_iou(np.array(boxes)[valid], seq.groundtruth[1:][valid]).mean()))
        if (k + 1) % 20 == 0:
            progress(
                f"dqn sequence {k + 1}/{args.rl_sequences}: epsilon {epsilon:.3f}, steps {steps}, "
                f"mean IoU (last 20) {np.mean(ious[-20:]):.3f}, loss "
                f"{np.mean(losses[-200:]) if losses else float('nan'):.4f}"
            )
    return {
        "steps": steps,
        "updates": updates,
        "loss": losses[:: max(1, len(losses) // 200)],
        "mean_reward": float(np.mean(rewards)) if rewards else 0.0,
        "sequence_mean_iou": ious,
    }


def train(args: TrackerArgs, progress=print) -> dict:
    import torch

    from skytrack.agent.qnet import RecurrentQNetwork
    from skytrack.training.dqn import numpy_weights, seed_everything

    seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    t0 = time.monotonic()
    rng = np.random.default_rng(args.seed)
    held_out = SequenceMaker(
        args.seed + 10_000
    )  # what `skytrack make-sequences --seed 10000` writes, for seed 0
    test = [held_out.sequence(args.frames) for _ in range(args.test_sequences)]
    progress(f"rendered {len(test)} held-out sequences ({time.monotonic() - t0:.0f} s)")
    net = RecurrentQNetwork(boxdqn.STATE_SIZE, boxdqn.N_ACTIONS)
    report = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()},
        "held_out": {},
    }
    if args.pretrained is None:
        streams, short = collect(
            SequenceMaker(args.seed, args.loose),
            args.pretrain_sequences,
            args.frames,
            args.expert_mix,
            args.extra_rollouts,
            rng,
            progress,
        )
        progress(f"collected {_count(streams, short)} labelled states ({time.monotonic() - t0:.0f} s)")
        report["pretrain"] = pretrain(net, streams, short, args, rng, progress)
    else:  # Q-learning only, from pretrained weights
        net.load_state_dict({k: torch.from_numpy(v) for k, v in boxdqn.load_weights(args.pretrained).items()})
        report["pretrain"] = {"from": str(args.pretrained)}
    pretrained = numpy_weights(net)
    report["held_out"]["dqn-peak"] = evaluate_sim("peak", test)
    report["held_out"]["dqn-pretrained"] = evaluate_sim(pretrained, test)
    progress(
        f"held-out AUC: peak only {report['held_out']['dqn-peak']['auc']:.3f}, "
        f"pretrained {report['held_out']['dqn-pretrained']['auc']:.3f} ({time.monotonic() - t0:.0f} s)"
    )
    # Q-learning has its own sequences and random streams: with --pretrained it repeats this phase exactly
    torch.manual_seed(args.seed + 1)
    report["dqn"] = reinforce(
        net,
        SequenceMaker(args.seed + 20_000, args.loose),
        args,
        np.random.default_rng(args.seed + 1),
        progress,
    )
    final = numpy_weights(net)
    report["held_out"]["dqn"] = evaluate_sim(final, test)
    progress(
        f"held-out AUC after DQN: {report['held_out']['dqn']['auc']:.3f} ({time.monotonic() - t0:.0f} s)"
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **final)
    if (
        args.pretrained is None
        or Path(args.pretrained).resolve() != out.with_name(out.stem + "_pretrained.npz").resolve()
    ):
        np.savez(out.with_name(out.stem + "_pretrained.npz"), **pretrained)
    report["seconds"] = time.monotonic() - t0
    report["parameters"] = int(sum(v.size for v in final.values()))
    out.with_suffix(".json").write_text(json.dumps(report, indent=1))
    return report
