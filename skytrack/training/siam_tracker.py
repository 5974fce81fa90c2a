"""Train the Siamese tracker's Q-network (agent.siamdqn) on real clips and on sequences the simulator renders.

The Q-network decides once per frame how far to believe the Siamese cue (agent/siamdqn/decisions.py). Its
data: the real clips of a folder given on the command line (`--data ../shared/data/train`: never the
evaluation clips), each run from its first frame at its own rate and at twice it (every second frame: a
faster target), and rendered sequences of the simulator (a car or pedestrian in a crowded city, seeds from
`seed`; the held-out set of `make-sequences` is seed 10000).

1. Supervised pretraining (ADNet's): the tracker runs over every sequence, deciding as the expert does or
   at random; every state is labelled with the expert's decision (the one whose box overlaps the truth
   most, follow unless another gains 0.02; keep while the target is not visible), and the network learns
   them as a classifier over windows of consecutive frames; the epoch best on held-out streams is kept.
2. Deep Q-learning: the tracker runs with the network's epsilon-greedy decisions; the reward is the seed's,
   clipped to [-1, 1] (decisions.reward); a replay memory of sequences, a target network, Double DQN, and
   DQfD's large-margin loss on the expert's decision beside the TD loss.

    skytrack train-tracker --data ../shared/data/train
    skytrack train-tracker --data ../shared/data/train --refine   # dqn-refine: the refiner's decision too
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from skytrack.agent import siamdqn
from skytrack.agent.metrics import rect_iou
from skytrack.agent.siamdqn import decisions as d
from skytrack.training.config import SiamTrackerArgs


class StridedSequence:
    """Every `stride`-th frame of an on-disk sequence, read when asked (a clip's frames stay on disk)."""

    def __init__(self, seq, stride: int) -> None:
        self.seq, self.idx = seq, list(range(0, len(seq.frames), stride))
        self.name = f"{seq.name}@{stride}"
        self.frames = [seq.frames[i] for i in self.idx]
        self.groundtruth = seq.groundtruth[self.idx]

    def image(self, i: int) -> np.ndarray:
        return self.seq.image(self.idx[i])


def _sequences(args: SiamTrackerArgs, progress) -> list:
    """The training sequences: the real clips at each stride, then the rendered ones."""
    from skytrack.agent.datasets import load_sequences
    from skytrack.training.tracker import SequenceMaker

    out: list = []
    if args.data is not None:
        for seq in load_sequences(Path(args.data)):
            out += [StridedSequence(seq, stride) for stride in args.strides]
        progress(f"{len(out)} real clip runs from {args.data}")
    maker = SequenceMaker(args.seed, loose=1.4)
    for k in range(args.sim_sequences):
        out.append(maker.sequence(args.frames))
        if (k + 1) % 40 == 0:
            progress(f"rendered {k + 1}/{args.sim_sequences} sequences")
    return out


def _ious(outcomes: np.ndarray, gt: np.ndarray) -> np.ndarray:
    return rect_iou(outcomes, np.repeat(gt[None], len(outcomes), 0))


def run(seq, choose, on_step=None, refine: bool = False) -> np.ndarray:
    """Run the tracker (`refine`: with the refiner's decision) through `seq` with `choose(obs, ious, visible)
    -> decision`; `on_step(obs, ious, visible, action)` per frame. Returns the boxes."""
    tracker = siamdqn.SiamDqnTracker(mode="policy", policy=None, refine=refine)
    now = {}

    def policy(obs, outcomes):
        gt = now["gt"]
        visible = not np.isnan(gt).any()
        ious = _ious(outcomes(), gt) if visible else np.zeros(tracker.n_actions)
        action = choose(obs, ious, visible)
        if on_step:
            on_step(obs, ious, visible, action)
        return action

    tracker.policy = policy
    tracker.init(seq.image(0), tuple(seq.groundtruth[0]))
    boxes = [seq.groundtruth[0]]
    for i in range(1, len(seq.frames)):
        now["gt"] = seq.groundtruth[i]
        box, _ = tracker.update(seq.image(i))
        boxes.append(box)
    return np.array(boxes)


def collect(sequences, mixes, rng: np.random.Generator, progress, refine: bool = False) -> list:
    """One stream per sequence and mix: (obs (T, S), expert labels (T,), mask (T,), rewards (T, N_ACTIONS)),
    the rewards every decision would have earned at that frame. Behaviour: the expert with probability
    `mix`; otherwise follow, or (a fifth of those frames) a random decision, so that the states are those
    a tracker that mostly follows meets, with its mistakes."""
    n_actions = d.sizes(refine)[0]
    streams = []
    for k, seq in enumerate(sequences):
        for mix in mixes:
            obs, labels, rewards = [], [], []

            def choose(o, ious, visible, mix=mix):
                label = d.expert(ious, visible)
                obs.append(o)
                labels.append(label)
                rewards.append([d.reward(ious, a, visible) for a in range(n_actions)])
                if rng.random() < mix:
                    return label
                return d.FOLLOW if rng.random() < 0.8 else int(rng.integers(n_actions))

            run(seq, choose, refine=refine)
            streams.append(
                (
                    np.array(obs, np.float32),
                    np.array(labels, np.int64),
                    np.ones(len(obs), np.float32),
                    np.array(rewards, np.float32),
                )
            )
        if (k + 1) % 20 == 0:
            progress(
                f"collected {k + 1}/{len(sequences)} sequences ({sum(len(s[0]) for s in streams)} states)"
            )
    return streams


def _windows(streams, window: int):
    """Windows of `window` consecutive frames (half overlapping), zero-padded: obs, labels, mask, rewards."""
    parts = [[], [], [], []]
    for stream in streams:
        n = len(stream[0])
        for start in range(0, max(1, n - window + 1), window // 2):
            for part, a in zip(parts, stream):
                piece = a[start : start + window]
                pad = [(0, window - len(piece))] + [(0, 0)] * (a.ndim - 1)
                part.append(np.pad(piece, pad))
    return [np.stack(p) for p in parts]


def pretrain(net, streams, args: SiamTrackerArgs, rng: np.random.Generator, progress) -> dict:
    """Supervised pretraining on what every decision would have earned: Q(s, a) regressed on the clipped
    reward of each decision at that frame (all of them are known from the ground truth), with
    cross-entropy on the expert's decision beside it (weight `ce_weight`). A tenth of the streams is held
    out; the epoch whose greedy decisions earn the most there is kept."""
    import copy

    import torch
    import torch.nn.functional as F

    n_val = max(1, len(streams) // 10)
    train_w = [torch.from_numpy(a) for a in _windows(streams[n_val:], args.window)]
    val_w = [torch.from_numpy(a) for a in _windows(streams[:n_val], args.window)]
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-3)

    def losses(part, idx):
        obs, lab, mask, rew = (t[idx] for t in part)
        q, _ = net(obs)
        m = mask.reshape(-1)
        mse = ((q - rew) ** 2).mean(-1).reshape(-1)
        n_actions = q.shape[-1]
        ce = F.cross_entropy(q.reshape(-1, n_actions), lab.reshape(-1), reduction="none")
        loss = ((mse + args.ce_weight * ce) * m).sum() / m.sum().clamp(min=1)
        earned = rew.reshape(-1, n_actions).gather(1, q.argmax(-1).reshape(-1, 1))[:, 0]
        return loss, float((earned * m).sum()), float(m.sum())

    history = {"loss": [], "earned": [], "val_earned": []}
    best, best_state = -np.inf, copy.deepcopy(net.state_dict())
    n = len(train_w[0])
    for epoch in range(args.epochs):
        total = earned = count = 0.0
        for idx in np.array_split(rng.permutation(n), max(1, n // args.batch)):
            loss, e, c = losses(train_w, torch.from_numpy(idx))
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            total, earned, count = total + float(loss.detach()) * c, earned + e, count + c
        with torch.no_grad():
            _, ve, vc = losses(val_w, torch.arange(len(val_w[0])))
        val = ve / max(vc, 1)
        history["loss"].append(total / max(count, 1))
        history["earned"].append(earned / max(count, 1))
        history["val_earned"].append(val)
        if val > best:
            best, best_state = val, copy.deepcopy(net.state_dict())
        if (epoch + 1) % 5 == 0 or epoch + 1 == args.epochs:
            progress(
                f"pretrain epoch {epoch + 1}/{args.epochs}: loss {history['loss'][-1]:.4f}, reward of the "
                f"greedy decisions {history['earned'][-1]:+.4f} (held out {val:+.4f}; follow earns 0)"
            )
    net.load_state_dict(best_state)
    history["best_val_earned"] = best
    return history


def reinforce(net, sequences, args: SiamTrackerArgs, rng: np.random.Generator, progress) -> dict:
    """Deep Q-learning from the pretrained network over the sequences, `rl_passes` times."""
    import copy

    import torch

    from skytrack.agent.replay import SequenceReplayMemory
    from skytrack.training.actor import linear_schedule
    from skytrack.training.dqn import learn_step

    target = copy.deepcopy(net)
    opt = torch.optim.Adam(net.parameters(), lr=args.rl_lr)
    n_actions, state_size = d.sizes(args.refine)
    memory = SequenceReplayMemory(args.buffer, state_size, 16, 1, seed=args.seed)
    steps = updates = 0
    losses, rewards = [], []
    order = [i for _ in range(args.rl_passes) for i in rng.permutation(len(sequences))]
    for k, i in enumerate(order):
        epsilon = linear_schedule(args.start_e, args.end_e, len(order), k)
        ctx = {"hc": net.initial_state(1), "pending": None}

        def choose(obs, ious, visible):
            with torch.no_grad():
                q, ctx["hc"] = net(torch.from_numpy(obs)[None, None], ctx["hc"])
            return int(rng.integers(n_actions)) if rng.random() < epsilon else int(q[0, 0].argmax())

        def on_step(obs, ious, visible, action):
            nonlocal steps, updates
            if ctx["pending"] is not None:
                p_obs, p_action, p_reward, p_label = ctx["pending"]
                memory.add(0, p_obs, p_action, p_reward, obs, False, False, p_label)
                steps += 1
                if steps > 4 * args.batch and steps % args.train_frequency == 0:
                    batch = memory.sample(args.batch)
                    loss, _ = learn_step(net, target, opt, batch, args.gamma, True, args.expert_margin_weight)
                    losses.append(loss)
                    updates += 1
                    if updates % args.target_sync == 0:
                        target.load_state_dict(net.state_dict())
            r = d.reward(ious, action, visible)
            rewards.append(r)
            ctx["pending"] = (obs, action, r, d.expert(ious, visible))

        run(sequences[i], choose, on_step, refine=args.refine)
        if ctx["pending"] is not None:
            p_obs, p_action, p_reward, p_label = ctx["pending"]
            memory.add(0, p_obs, p_action, p_reward, p_obs, True, True, p_label)
        if (k + 1) % 40 == 0:
            progress(
                f"dqn sequence {k + 1}/{len(order)}: epsilon {epsilon:.3f}, steps {steps}, mean reward (last "
                f"2000) {np.mean(rewards[-2000:]):.3f}, loss {np.mean(losses[-200:]) if losses else 0:.4f}"
            )
    return {
        "steps": steps,
        "updates": updates,
        "loss": losses[:: max(1, len(losses) // 200)],
        "mean_reward": float(np.mean(rewards)) if rewards else 0.0,
    }


def auc(weights, sequences, refine: bool = False) -> float:
    """Success AUC over the sequences with these weights ("peak": always follow; with `refine`, the refiner's
    reading reported by cf-dqn's rule)."""
    from skytrack.agent.evaluation import aggregate, run_sequence

    if isinstance(weights, str):
        tracker = siamdqn.SiamDqnTracker(mode="peak", refine=refine)
    else:
        tracker = siamdqn.SiamDqnTracker(weights, refine=refine)
    return aggregate([run_sequence(tracker, s) for s in sequences])["auc"]


def train(args: SiamTrackerArgs, progress=print) -> dict:
    import torch

    from skytrack.agent.qnet import RecurrentQNetwork
    from skytrack.training.dqn import numpy_weights, seed_everything
    from skytrack.training.tracker import SequenceMaker

    seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    t0 = time.monotonic()
    rng = np.random.default_rng(args.seed)
    sequences = _sequences(args, progress)
    progress(f"{len(sequences)} training sequences ({time.monotonic() - t0:.0f} s)")
    streams = collect(sequences, args.expert_mixes, rng, progress, refine=args.refine)
    order = rng.permutation(len(streams))  # the held-out tenth mixes real and rendered streams
    streams = [streams[i] for i in order]
    progress(f"collected {sum(len(s[0]) for s in streams)} labelled states ({time.monotonic() - t0:.0f} s)")
    n_actions, state_size = d.sizes(args.refine)
    net = RecurrentQNetwork(state_size, n_actions)
    report = {"args": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()}}
    report["pretrain"] = pretrain(net, streams, args, rng, progress)
    out = Path(args.out)
    if args.refine and out == siamdqn.WEIGHTS:
        out = siamdqn.REFINE_WEIGHTS  # (the default out, taken with the refiner's decision)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out.with_name(out.stem + "_pretrained.npz"), **numpy_weights(net))
    progress(
        f"pretrained weights: {out.with_name(out.stem + '_pretrained.npz')} ({time.monotonic() - t0:.0f} s)"
    )
    pretrained = numpy_weights(net)
    torch.manual_seed(args.seed + 1)
    report["dqn"] = reinforce(net, sequences, args, np.random.default_rng(args.seed + 1), progress)
    # validation (rendered, seeds from seed + 5000: neither training's nor make-sequences' 10000) picks what
    # ships: the Q-learned weights unless they track worse than the pretrained ones there
    maker = SequenceMaker(args.seed + 5_000, loose=1.4)
    val = [maker.sequence(args.frames) for _ in range(args.val_sequences)]
    report["validation"] = {
        name: auc(w, val, refine=args.refine and name != "peak")
        for name, w in (("peak", "peak"), ("pretrained", pretrained), ("dqn", numpy_weights(net)))
    }
    if args.refine:
        report["validation"]["peak-refine"] = auc("peak", val, refine=True)
    progress(f"validation AUC: {report['validation']}")
    final = (
        numpy_weights(net)
        if report["validation"]["dqn"] >= report["validation"]["pretrained"]
        else pretrained
    )
    report["shipped"] = "dqn" if final is not pretrained else "pretrained"
    np.savez(out, **final)
    report["seconds"] = time.monotonic() - t0
    report["parameters"] = int(sum(v.size for v in final.values()))
    out.with_suffix(".json").write_text(json.dumps(report, indent=1))
    progress(f"weights: {out} ({report['parameters']} parameters, {report['seconds']:.0f} s)")
    return report
