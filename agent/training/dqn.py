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

    skytrack train --total-timesteps 200000 --num-envs 2 --run-dir runs/train
"""

from __future__ import annotations

import copy
import csv
import json
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from agent.flight import N_FLIGHT_ACTIONS, ObservationBuilder
from agent.qnet import RecurrentQNetwork
from agent.replay import SequenceReplayMemory


@dataclass
class Args:
    """Everything a training run needs; `skytrack train --help` shows the same fields."""

    run_dir: Path = Path("runs/train")
    """folder for TensorBoard events, episodes.csv, checkpoints, plots and the final weights"""
    scenarios: tuple[str, ...] = ("car-straight", "car-turns")
    """built-in scenarios; each episode of each environment draws one"""
    tracker: str = "kcf"
    """tracking unit the agent sees through"""
    episode_s: float = 60.0
    """episode time limit, seconds of sim time"""
    image_scale: float = 0.5
    """render and track at this fraction of the camera's 640x480 (observations are normalised, so the policy flies at any size)"""
    seed: int = 1
    """seeds Python, NumPy, torch and the worlds"""
    total_timesteps: int = 200_000
    """environment steps (camera frames) over all environments"""
    num_envs: int = 2
    """environments stepped in parallel (one process each when more than one)"""
    learning_rate: float = 5e-4
    """Adam learning rate"""
    buffer_size: int = 100_000
    """replay memory capacity, steps"""
    seq_len: int = 16
    """length of the replayed sequences"""
    batch_size: int = 32
    """sequences per gradient step"""
    gamma: float = 0.97
    """discount factor"""
    target_network_frequency: int = 2_000
    """environment steps between target-network syncs"""
    start_e: float = 1.0
    """epsilon at the start"""
    end_e: float = 0.05
    """epsilon at the end of the schedule"""
    exploration_fraction: float = 0.5
    """fraction of total_timesteps over which epsilon falls"""
    learning_starts: int = 5_000
    """environment steps before learning starts"""
    train_frequency: int = 4
    """environment steps between gradient steps"""
    double_dqn: bool = False
    """use Double DQN targets"""
    expert: str | None = None
    """"pid": the PID visual servo demonstrates (it sees what the agent sees); DQfD's large-margin loss keeps its action ahead"""
    expert_margin_weight: float = 1.0
    """weight of that margin loss against the TD loss"""
    expert_steps: int = 0
    """for this many first steps the expert flies (its actions, with epsilon's random ones): DQfD's demonstrations"""
    checkpoint_every: int = 20_000
    """environment steps between checkpoints"""
    resume: Path | None = None
    """checkpoint to resume from (with the replay memory, when it is the run's latest checkpoint)"""
    init: Path | None = None
    """weights (a flight_dqn.pt) to start from instead of random ones: fine-tuning, with its own step count"""
    held_out: int = 64
    """held-out sequences on which mean and max Q are tracked (the seed's Figure 7)"""
    progress: bool = True
    """show a rich progress bar"""


MEMORY_FILE = "replay_memory.pt"


def seed_everything(seed: int) -> None:
    """The one seeding function: Python, NumPy, torch (the worlds are seeded per environment)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    slope = (end_e - start_e) / max(1, duration)
    return max(slope * t + start_e, end_e)


def make_env(scenario: str | tuple[str, ...], tracker: str, episode_s: float, image_scale: float = 1.0,
             expert: str | None = None) -> Callable[[], gym.Env]:
    def thunk() -> gym.Env:
        from agent.training.env import EnvConfig, TrackingEnv

        return TrackingEnv(EnvConfig(scenario=scenario, tracker=tracker, episode_s=episode_s, image_scale=image_scale,
                                     expert=expert))

    return thunk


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
    return loss, q_taken.detach()


MARGIN = 0.8


def margin_loss(net, batch: dict, margin: float = MARGIN):
    """DQfD's large-margin loss: the expert's action must score `margin` above every other, where it is known
    (labels >= 0)."""
    q, _ = net(torch.from_numpy(batch["obs"]))
    labels = torch.from_numpy(batch["labels"])
    known = (labels >= 0).float() * torch.from_numpy(batch["mask"])
    safe = labels.clamp(min=0)
    margins = torch.full_like(q, margin).scatter(2, safe.unsqueeze(-1), 0.0)
    loss = (q + margins).max(2).values - q.gather(2, safe.unsqueeze(-1)).squeeze(-1)
    return (loss * known).sum() / known.sum().clamp(min=1.0)


def plot_history(h: History, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    panels = [
        ("figure6_lr_loss.png", ("learning rate", h.lr), ("TD loss", h.loss)),
        ("figure7_q_values.png", ("mean Q (held-out states)", h.mean_q), ("max Q (held-out states)", h.max_q)),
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


def _labels(infos: dict, n: int) -> np.ndarray:
    """The demonstrator's action per environment, -1 where there is none."""
    if "expert_action" not in infos:
        return np.full(n, -1, np.int64)
    have = infos.get("_expert_action", np.ones(n, bool))
    return np.where(have, infos["expert_action"], -1).astype(np.int64)


def train(args: Args) -> dict:
    run_dir = Path(args.run_dir)
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    seed_everything(args.seed)
    torch.set_num_threads(1)  # the environments' processes need the other cores more than this small network
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run_dir / "tensorboard"))
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items()))
    (run_dir / "args.json").write_text(json.dumps({k: str(v) for k, v in asdict(args).items()}, indent=1))

    # every environment draws its episodes' scenarios from all of them
    thunks = [make_env(tuple(args.scenarios), args.tracker, args.episode_s, args.image_scale, args.expert)
              for _ in range(args.num_envs)]
    if args.num_envs > 1:
        envs = gym.vector.AsyncVectorEnv(thunks, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    else:
        envs = gym.vector.SyncVectorEnv(thunks, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    n, obs_size = args.num_envs, ObservationBuilder.SIZE

    q = RecurrentQNetwork(obs_size, N_FLIGHT_ACTIONS)
    optimizer = torch.optim.Adam(q.parameters(), lr=args.learning_rate)
    start_step = 0
    history = History()
    if args.init:
        q.load_state_dict(torch.load(args.init, map_location="cpu", weights_only=True))
    target = copy.deepcopy(q)
    memory = SequenceReplayMemory(args.buffer_size, obs_size, args.seq_len, n_streams=n, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    episodes = 0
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
                rng.bit_generator.state = mem["rng"]
            else:
                print(f"{saved} is from step {mem['global_step']}, not {start_step}: the replay memory starts empty")

    csv_path = run_dir / "episodes.csv"
    new_csv = not csv_path.exists() or not args.resume
    csv_file = open(csv_path, "w" if new_csv else "a", newline="")
    table = csv.writer(csv_file)
    if new_csv:
        table.writerow(["episode", "time_step", "duration_s", "epsilon", "total_reward", "avg_max_q", "avg_loss", "mode"])

    obs, infos = envs.reset(seed=[args.seed + i for i in range(n)])
    labels = _labels(infos, n)
    state = q.initial_state(n)
    done = np.zeros(n, np.float32)
    ep_reward = np.zeros(n)
    ep_maxq = np.zeros(n)
    ep_len = np.zeros(n, np.int64)
    ep_random = np.zeros(n, np.int64)
    ep_expert = np.zeros(n, np.int64)
    ep_losses: list[list[float]] = [[] for _ in range(n)]
    held_out: np.ndarray | None = None
    last_loss = float("nan")
    start_time = time.time()
    duration = int(args.exploration_fraction * args.total_timesteps)

    progress = None
    if args.progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        progress = Progress(TextColumn("training"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                            TextColumn("{task.description}"))
        progress.start()
        task = progress.add_task("", total=args.total_timesteps, completed=start_step)

    global_step = start_step
    try:
        while global_step < args.total_timesteps:
            epsilon = linear_schedule(args.start_e, args.end_e, duration, global_step)
            with torch.no_grad():
                qv, state = q.step(torch.from_numpy(obs), state, torch.from_numpy(done))
            greedy = qv.argmax(1).numpy()
            explore = rng.random(n) < epsilon
            demonstrating = global_step < args.expert_steps and (labels >= 0).all()
            actions = np.where(explore, rng.integers(0, N_FLIGHT_ACTIONS, n), labels if demonstrating else greedy)
            next_obs, rewards, terminated, truncated, infos = envs.step(actions)
            ended = np.logical_or(terminated, truncated)
            real_next = next_obs.copy()
            if ended.any() and "final_obs" in infos:
                for i in np.nonzero(ended)[0]:
                    real_next[i] = infos["final_obs"][i]
            for i in range(n):
                memory.add(i, obs[i], int(actions[i]), float(rewards[i]), real_next[i], bool(ended[i]), bool(terminated[i]),
                           label=int(labels[i]))
            labels = _labels(infos, n)  # the demonstrator's actions for next_obs (after a reset: for the new episode's)
            ep_reward += rewards
            ep_maxq += qv.max(1).values.numpy()
            ep_len += 1
            ep_random += explore
            ep_expert += demonstrating & ~explore
            global_step += n

            for i in np.nonzero(ended)[0]:
                episodes += 1
                avg_loss = float(np.mean(ep_losses[i])) if ep_losses[i] else float("nan")
                mode = "random" if ep_random[i] > ep_len[i] / 2 else ("expert" if ep_expert[i] > ep_len[i] / 2 else "greedy")
                dur = ep_len[i] / 30.0
                table.writerow([episodes, global_step, f"{dur:.2f}", f"{epsilon:.4f}", f"{ep_reward[i]:.3f}",
                                f"{ep_maxq[i] / ep_len[i]:.4f}", f"{avg_loss:.5f}", mode])
                csv_file.flush()
                writer.add_scalar("charts/episodic_return", ep_reward[i], global_step)
                writer.add_scalar("charts/episodic_length", ep_len[i], global_step)
                writer.add_scalar("charts/avg_max_q", ep_maxq[i] / ep_len[i], global_step)
                ep_reward[i] = ep_maxq[i] = ep_len[i] = ep_random[i] = ep_expert[i] = 0
                ep_losses[i] = []
            obs = next_obs
            done = ended.astype(np.float32)

            if global_step >= args.learning_starts and len(memory) > args.seq_len * n:
                if held_out is None:
                    held_out = memory.sample(args.held_out)["obs"]
                if (global_step // n) % max(1, args.train_frequency // n) == 0:
                    batch = memory.sample(args.batch_size)
                    loss, q_taken = td_loss(q, target, batch, args.gamma, args.double_dqn)
                    if args.expert:
                        loss = loss + args.expert_margin_weight * margin_loss(q, batch)
                    optimizer.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(q.parameters(), 10.0)
                    optimizer.step()
                    last_loss = loss.item()
                    for i in range(n):
                        ep_losses[i].append(last_loss)
                    if (global_step // n) % 50 == 0:
                        writer.add_scalar("losses/td_loss", last_loss, global_step)
                        writer.add_scalar("losses/q_values", float(q_taken.mean()), global_step)
            if global_step % max(n, (args.target_network_frequency // n) * n) < n:
                target.load_state_dict(q.state_dict())
            if (global_step // n) % 250 == 0:
                sps = (global_step - start_step) / max(1e-9, time.time() - start_time)
                writer.add_scalar("charts/SPS", sps, global_step)
                writer.add_scalar("charts/epsilon", epsilon, global_step)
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
                    progress.update(task, completed=global_step, description=f"eps {epsilon:.2f} SPS {sps:.0f}")
            if global_step % max(n, (args.checkpoint_every // n) * n) < n or global_step >= args.total_timesteps:
                torch.save({"q": q.state_dict(), "target": target.state_dict(), "optimizer": optimizer.state_dict(),
                            "global_step": global_step, "episodes": episodes, "history": asdict(history),
                            "args": {k: str(v) for k, v in asdict(args).items()}},
                           run_dir / "checkpoints" / f"step{global_step:08d}.pt")
                # the replay memory (tens of MB) is kept for the latest checkpoint only
                torch.save({"global_step": global_step, "memory": memory.state_dict(), "rng": rng.bit_generator.state},
                           run_dir / "checkpoints" / MEMORY_FILE)
    finally:
        if progress:
            progress.stop()
        envs.close()
        writer.close()
        csv_file.close()
    sps = (global_step - start_step) / max(1e-9, time.time() - start_time)
    torch.save(q.state_dict(), run_dir / "flight_dqn.pt")
    plot_history(history, run_dir / "plots")
    return {"global_step": global_step, "episodes": episodes, "sps": sps, "weights": str(run_dir / "flight_dqn.pt")}
