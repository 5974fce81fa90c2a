"""Deep Q-learning of the flight policy, as in the seed: a recurrent Q-network
(LSTM 64 -> Dense 32 relu -> Q), replay memory of sequences, a target
network synced at a set interval, epsilon-greedy exploration and rewards
clipped to [-1, 1]; Double DQN as an option.

Reads top to bottom like CleanRL's dqn_atari.py: `Args` is the whole
configuration, one seeding block, TensorBoard tags namespaced
(`charts/...`, `losses/...`). Per episode it writes the seed's Table 2
summary (time step, duration, epsilon, total reward, average max Q, average
loss, random or greedy mode) to TensorBoard and `episodes.csv`, and at the
end plots like the seed's Figures 6-8.

With `expert="pid"` (DQfD, Hester et al. 2018) the PID visual servo, which
sees only what the agent sees, demonstrates as the agent flies: each stored
step carries the discrete action that moves the commanded velocity towards the
PID's, and a large-margin loss keeps that action MARGIN ahead of the others
beside the TD loss, so the Q-learning refines a sound policy instead of
overwriting it; for the first `expert_steps` the PID flies (demonstrations,
with epsilon's random actions mixed in), then the network does.

Acting and learning overlap as in Ape-X (Horgan et al. 2018): each environment
is an `Actor` in a Ray worker process (`ray_actors`: on this machine or spread
over a Ray cluster; restarted by Ray if it dies) with a copy of the network, flying rounds of
`actor_steps` steps with the weights of the round's start while the learner
takes the round's gradient steps; rounds start and weights change at set
steps, so a run is the same for a seed whatever the machine's timing.

    skytrack train --total-timesteps 200000 --num-envs 2 --run-dir runs/train
"""

from __future__ import annotations

import copy
import csv
import json
import os
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from skytrack.agent.flight import N_FLIGHT_ACTIONS, ObservationBuilder
from skytrack.agent.qnet import RecurrentQNetwork
from skytrack.agent.replay import SequenceReplayMemory
from skytrack.training import ray_actors
from skytrack.training.config import Args

MEMORY_FILE = "replay_memory.pt"
LOG_EVERY = 500  # environment steps between TensorBoard's charts and the plots' samples


def seed_everything(seed: int) -> None:
    """The one seeding function: Python, NumPy, torch (the worlds are seeded per environment)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


@dataclass
class History:
    """What the plots show, sampled during training."""

    steps: list[int] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    lr: list[float] = field(default_factory=list)
    mean_q: list[float] = field(default_factory=list)
    max_q: list[float] = field(default_factory=list)
    epsilon: list[float] = field(default_factory=list)
    memory_mb: list[float] = field(default_factory=list)


def td_loss(q: RecurrentQNetwork, target: RecurrentQNetwork, batch: dict, gamma: float, double: bool):
    """Masked Huber TD loss over the batch's sequences; returns (loss, Q of the actions taken, all online
    Q values
    with their graph, so that margin_loss can reuse them)."""
    obs = torch.from_numpy(batch["obs"])
    next_obs = torch.from_numpy(batch["next_obs"])
    actions = torch.from_numpy(batch["actions"])
    rewards = torch.from_numpy(batch["rewards"])
    terminals = torch.from_numpy(batch["terminals"])
    mask = torch.from_numpy(batch["mask"])
    q_all, _ = q(obs)
    q_taken = q_all.gather(2, actions.unsqueeze(-1)).squeeze(-1)
    with torch.no_grad():
        q_next_target, _ = target(next_obs)
        if double:
            q_next_online, _ = q(next_obs)
            best = q_next_online.argmax(2, keepdim=True)
            next_value = q_next_target.gather(2, best).squeeze(-1)
        else:
            next_value = q_next_target.max(2).values
        td_target = rewards + gamma * (1.0 - terminals) * next_value
    loss = (F.smooth_l1_loss(q_taken, td_target, reduction="none") * mask).sum() / mask.sum().clamp(min=1.0)
    return loss, q_taken.detach(), q_all


MARGIN = 0.8


def margin_loss(net, batch: dict, margin: float = MARGIN, q: torch.Tensor | None = None):
    """DQfD's large-margin loss: the expert's action must score `margin` above every other, where it is known
    (labels >= 0). `q`: the net's Q values over batch["obs"] when td_loss has computed them already."""
    if q is None:
        q, _ = net(torch.from_numpy(batch["obs"]))
    labels = torch.from_numpy(batch["labels"])
    known = (labels >= 0).float() * torch.from_numpy(batch["mask"])
    safe = labels.clamp(min=0)
    margins = torch.full_like(q, margin).scatter(2, safe.unsqueeze(-1), 0.0)
    loss = (q + margins).max(2).values - q.gather(2, safe.unsqueeze(-1)).squeeze(-1)
    return (loss * known).sum() / known.sum().clamp(min=1.0)


def learn_step(net, target, optimizer, batch: dict, gamma: float, double: bool, margin_weight: float = 0.0):
    """One gradient step of the recurrent DQN: the TD loss, plus DQfD's margin loss times `margin_weight`
    where it is > 0, gradients clipped to norm 10. Returns (loss, Q of the actions taken)."""
    loss, q_taken, q_all = td_loss(net, target, batch, gamma, double)
    if margin_weight > 0:
        loss = loss + margin_weight * margin_loss(net, batch, q=q_all)
    optimizer.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
    optimizer.step()
    return loss.item(), q_taken


def numpy_weights(net) -> dict[str, np.ndarray]:
    """The network's state as float32 NumPy arrays (what the NumPy inference and the .npz files take)."""
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in net.state_dict().items()}


def plot_history(h: History, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    panels = [
        ("figure6_lr_loss.png", ("learning rate", h.lr), ("TD loss", h.loss)),
        (
            "figure7_q_values.png",
            ("mean Q (held-out states)", h.mean_q),
            ("max Q (held-out states)", h.max_q),
        ),
        ("figure8_epsilon_memory.png", ("epsilon", h.epsilon), ("replay memory used (MB)", h.memory_mb)),
    ]
    for name, left, right in panels:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=90)
        for ax, (label, ys) in zip(axes, (left, right)):
            ax.plot(h.steps[: len(ys)], ys)
            ax.set_xlabel("environment steps")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(folder / name)
        plt.close(fig)
        out.append(folder / name)
    return out


def _crossed(before: int, now: int, every: int) -> bool:
    """Did the steps from `before` to `now` pass a multiple of `every`?"""
    return now // max(1, every) > before // max(1, every)


def train(args: Args) -> dict:
    run_dir = Path(args.run_dir)
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    seed_everything(args.seed)
    torch.set_num_threads(1)  # the actors' processes need the other cores more than this small network
    from torch.utils.tensorboard import SummaryWriter

    n, obs_size = args.num_envs, ObservationBuilder.SIZE
    q = RecurrentQNetwork(obs_size, N_FLIGHT_ACTIONS)
    optimizer = torch.optim.Adam(q.parameters(), lr=args.learning_rate)
    start_step = 0
    history = History()
    if args.init:
        q.load_state_dict(torch.load(args.init, map_location="cpu", weights_only=True))
    target = copy.deepcopy(q)
    memory = SequenceReplayMemory(args.buffer_size, obs_size, args.seq_len, n_streams=n, seed=args.seed)
    episodes = 0

    def learn(batch: dict) -> tuple[float, torch.Tensor]:
        margin = args.expert_margin_weight if args.expert else 0.0
        return learn_step(q, target, optimizer, batch, args.gamma, args.double_dqn, margin)

    if args.resume:
        ckpt = torch.load(args.resume, weights_only=False)
        q.load_state_dict(ckpt["q"])
        target.load_state_dict(ckpt.get("target", ckpt["q"]))  # older checkpoints kept no target network
        optimizer.load_state_dict(ckpt["optimizer"])
        start_step = int(ckpt["global_step"])
        episodes = int(ckpt.get("episodes", 0))
        history = History(**ckpt["history"])
        saved = Path(args.resume).with_name(MEMORY_FILE)
        if saved.exists():
            mem = torch.load(saved, weights_only=False)
            if mem["global_step"] == start_step:
                memory.load_state_dict(mem["memory"])
            else:
                print(
                    f"{saved} is from step {mem['global_step']}, not {start_step}: the replay memory starts "
                    "empty"
                )

    # the actors: one environment each, a Ray actor each, on this machine or over the cluster (a resumed
    # run's actors draw new episodes and exploration, seeded by the step they start at)
    owned = not ray_actors.connected()  # a Ray this run starts (or joins) is let go at its end
    joined = ray_actors.connect(args.address, cpus=max(os.cpu_count() or 1, n))
    actors = [ray_actors.RayActor(args, i, start_step) for i in range(n)]
    writer = csv_file = progress = None
    global_step = start_step
    try:
        for actor in actors:
            actor.wait_ready()
        nodes = sorted({actor.node for actor in actors})
        print(f"{n} actors on {len(nodes)} Ray node(s) ({joined})", flush=True)
        writer = SummaryWriter(str(run_dir / "tensorboard"))
        writer.add_text(
            "hyperparameters",
            "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items()),
        )
        (run_dir / "args.json").write_text(json.dumps({k: str(v) for k, v in asdict(args).items()}, indent=1))
        csv_path = run_dir / "episodes.csv"
        new_csv = not csv_path.exists() or not args.resume
        csv_file = open(csv_path, "w" if new_csv else "a", newline="")
        table = csv.writer(csv_file)
        if new_csv:
            table.writerow(
                [
                    "episode",
                    "time_step",
                    "duration_s",
                    "epsilon",
                    "total_reward",
                    "avg_max_q",
                    "avg_loss",
                    "mode",
                ]
            )
        ep_reward = np.zeros(n)
        ep_maxq = np.zeros(n)
        ep_len = np.zeros(n, np.int64)
        ep_random = np.zeros(n, np.int64)
        ep_expert = np.zeros(n, np.int64)
        ep_losses: list[list[float]] = [[] for _ in range(n)]
        held_out: np.ndarray | None = None
        last_loss, q_mean = float("nan"), float("nan")
        if args.progress:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            progress = Progress(
                TextColumn("training"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.description}"),
            )
            progress.start()
            task = progress.add_task("", total=args.total_timesteps, completed=start_step)

        def round_steps(step: int) -> int:  # steps per environment in the round that starts at `step`
            return min(args.actor_steps, -(-(args.total_timesteps - step) // n))

        def launch(step: int) -> int:
            steps = round_steps(step)
            # copies as NumPy arrays: a pickled tensor would share the learner's live storage with the actor
            weights = ray_actors.put({k: v.detach().numpy().copy() for k, v in q.state_dict().items()})
            for actor in actors:
                actor.start(weights, step, steps, n)
            return steps

        start_time = time.time()
        steps = launch(global_step) if global_step < args.total_timesteps else 0
        while steps:
            # while the actors fly this round, learn from what the memory held when it started: one gradient
            # step per train_frequency environment steps, whatever the number of environments
            end = global_step + steps * n
            if end >= args.learning_starts and len(memory) > args.seq_len * n:
                if held_out is None:
                    held_out = memory.sample(args.held_out)["obs"]
                for _ in range(end // args.train_frequency - global_step // args.train_frequency):
                    last_loss, q_taken = learn(memory.sample(args.batch_size))
                    q_mean = float(q_taken.mean())
                    for i in range(n):
                        ep_losses[i].append(last_loss)
            rounds = [actor.result() for actor in actors]
            previous, global_step = global_step, end
            steps = (
                launch(global_step) if global_step < args.total_timesteps else 0
            )  # the next round flies on

            for k in range(len(rounds[0]["actions"])):
                for i, r in enumerate(rounds):
                    memory.add(
                        i,
                        r["obs"][k],
                        int(r["actions"][k]),
                        float(r["rewards"][k]),
                        r["next_obs"][k],
                        bool(r["ended"][k]),
                        bool(r["terminated"][k]),
                        label=int(r["labels"][k]),
                    )
                    ep_reward[i] += r["rewards"][k]
                    ep_maxq[i] += r["max_q"][k]
                    ep_len[i] += 1
                    ep_random[i] += r["explore"][k]
                    ep_expert[i] += r["demonstrating"][k] and not r["explore"][k]
                    epsilon = float(r["epsilon"][k])
                    if not r["ended"][k]:
                        continue
                    episodes += 1
                    step = previous + (k + 1) * n
                    avg_loss = float(np.mean(ep_losses[i])) if ep_losses[i] else float("nan")
                    mode = (
                        "random"
                        if ep_random[i] > ep_len[i] / 2
                        else "expert"
                        if ep_expert[i] > ep_len[i] / 2
                        else "greedy"
                    )
                    table.writerow(
                        [
                            episodes,
                            step,
                            f"{ep_len[i] / 30.0:.2f}",
                            f"{epsilon:.4f}",
                            f"{ep_reward[i]:.3f}",
                            f"{ep_maxq[i] / ep_len[i]:.4f}",
                            f"{avg_loss:.5f}",
                            mode,
                        ]
                    )
                    writer.add_scalar("charts/episodic_return", ep_reward[i], step)
                    writer.add_scalar("charts/episodic_length", ep_len[i], step)
                    writer.add_scalar("charts/avg_max_q", ep_maxq[i] / ep_len[i], step)
                    ep_reward[i] = ep_maxq[i] = ep_len[i] = ep_random[i] = ep_expert[i] = 0
                    ep_losses[i] = []
            csv_file.flush()

            if _crossed(previous, global_step, args.target_network_frequency):
                target.load_state_dict(q.state_dict())
            if _crossed(previous, global_step, LOG_EVERY) or not steps:
                sps = (global_step - start_step) / max(1e-9, time.time() - start_time)
                writer.add_scalar("charts/SPS", sps, global_step)
                writer.add_scalar("charts/epsilon", epsilon, global_step)
                writer.add_scalar("losses/td_loss", last_loss, global_step)
                writer.add_scalar("losses/q_values", q_mean, global_step)
                mem_mb = memory.nbytes * len(memory) / (memory.per * n) / 1e6
                writer.add_scalar("charts/replay_memory_mb", mem_mb, global_step)
                history.steps.append(global_step)
                history.loss.append(last_loss)
                history.lr.append(optimizer.param_groups[0]["lr"])
                history.epsilon.append(epsilon)
                history.memory_mb.append(mem_mb)
                if held_out is not None:
                    with torch.no_grad():
                        qh, _ = q(torch.from_numpy(held_out))
                    history.mean_q.append(float(qh.mean()))
                    history.max_q.append(float(qh.max(2).values.mean()))
                    writer.add_scalar("charts/held_out_mean_q", history.mean_q[-1], global_step)
                    writer.add_scalar("charts/held_out_max_q", history.max_q[-1], global_step)
                else:
                    history.mean_q.append(float("nan"))
                    history.max_q.append(float("nan"))
                if progress:
                    progress.update(
                        task, completed=global_step, description=f"eps {epsilon:.2f} SPS {sps:.0f}"
                    )
            if _crossed(previous, global_step, args.checkpoint_every) or not steps:
                torch.save(
                    {
                        "q": q.state_dict(),
                        "target": target.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "global_step": global_step,
                        "episodes": episodes,
                        "history": asdict(history),
                        "args": {k: str(v) for k, v in asdict(args).items()},
                    },
                    run_dir / "checkpoints" / f"step{global_step:08d}.pt",
                )
                # the replay memory (tens of MB) is kept for the latest checkpoint only
                torch.save(
                    {"global_step": global_step, "memory": memory.state_dict()},
                    run_dir / "checkpoints" / MEMORY_FILE,
                )
    finally:
        if progress:
            progress.stop()
        for actor in actors:
            actor.close()
        if owned:
            ray_actors.disconnect()
        if writer:
            writer.close()
        if csv_file:
            csv_file.close()
    sps = (global_step - start_step) / max(1e-9, time.time() - start_time)
    torch.save(q.state_dict(), run_dir / "flight_dqn.pt")
    plot_history(history, run_dir / "plots")
    return {
        "global_step": global_step,
        "episodes": episodes,
        "sps": sps,
        "weights": str(run_dir / "flight_dqn.pt"),
        "actor_restarts": sum(actor.restarts for actor in actors),
        "nodes": len({actor.node for actor in actors}),
    }
