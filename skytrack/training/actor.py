"""The environment actor: one lockstep environment and a copy of the Q-network, flying rounds of
epsilon-greedy steps with the weights of the round's start (Ape-X's actors). `ray_actors` hosts it in a
Ray worker; `dqn.train` is its learner."""

from __future__ import annotations

import numpy as np
import torch

from skytrack.agent.flight import N_FLIGHT_ACTIONS, ObservationBuilder
from skytrack.agent.qnet import RecurrentQNetwork
from skytrack.training.config import Args


def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    slope = (end_e - start_e) / max(1, duration)
    return max(slope * t + start_e, end_e)


def env_config(args: Args):
    """The environment every actor flies: all of args' scenarios, each episode drawing one."""
    from skytrack.training.env import EnvConfig

    return EnvConfig(
        scenario=tuple(args.scenarios),
        tracker=args.tracker,
        episode_s=args.episode_s,
        image_scale=args.image_scale,
        expert=args.expert,
        setup=args.setup,
        base=args.base,
        approach=args.approach,
    )


class Actor:
    """One environment and a copy of the Q-network: flies rounds of epsilon-greedy steps with the weights
    it was
    given at the round's start (Ape-X's actors), so that environments never wait for each other or the learner
    within a round. Its exploration draws from its own generator, so a run is the same whatever the timing."""

    def __init__(self, args: Args, index: int, first_step: int) -> None:
        from skytrack.training.env import TrackingEnv

        torch.set_num_threads(1)
        self.args = args
        self.env = TrackingEnv(env_config(args))
        self.q = RecurrentQNetwork(ObservationBuilder.SIZE, N_FLIGHT_ACTIONS)
        self.rng = np.random.default_rng([args.seed, index, first_step])
        self.obs, info = self.env.reset(seed=args.seed + index + first_step)
        self.label = int(info.get("expert_action", -1))  # the demonstrator's action for self.obs
        self.state = self.q.initial_state(1)

    def fly(
        self, weights: dict[str, np.ndarray], first_step: int, steps: int, n_envs: int
    ) -> dict[str, np.ndarray]:
        """`steps` steps of this environment; its k-th is global step first_step + k * n_envs
        (epsilon's clock)."""
        a = self.args
        # copies: the object store hands every actor the same read-only arrays
        self.q.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in weights.items()})
        size = ObservationBuilder.SIZE
        out = {
            "obs": np.empty((steps, size), np.float32),
            "next_obs": np.empty((steps, size), np.float32),
            "actions": np.empty(steps, np.int64),
            "rewards": np.empty(steps),
            "ended": np.empty(steps, bool),
            "terminated": np.empty(steps, bool),
            "labels": np.empty(steps, np.int64),
            "explore": np.empty(steps, bool),
            "demonstrating": np.empty(steps, bool),
            "max_q": np.empty(steps),
            "epsilon": np.empty(steps),
        }
        duration = int(a.exploration_fraction * a.total_timesteps)
        for k in range(steps):
            step = first_step + k * n_envs
            epsilon = linear_schedule(a.start_e, a.end_e, duration, step)
            with torch.no_grad():
                qv, self.state = self.q.step(torch.from_numpy(self.obs)[None], self.state, torch.zeros(1))
            explore = bool(self.rng.random() < epsilon)
            random_action = int(self.rng.integers(0, N_FLIGHT_ACTIONS))
            demonstrating = step < a.expert_steps and self.label >= 0
            action = random_action if explore else (self.label if demonstrating else int(qv[0].argmax()))
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            ended = terminated or truncated
            for key, value in (
                ("obs", self.obs),
                ("next_obs", next_obs),
                ("actions", action),
                ("rewards", reward),
                ("ended", ended),
                ("terminated", terminated),
                ("labels", self.label),
                ("explore", explore),
                ("demonstrating", demonstrating),
                ("max_q", float(qv[0].max())),
                ("epsilon", epsilon),
            ):
                out[key][k] = value
            if ended:
                next_obs, info = self.env.reset()
                self.state = self.q.initial_state(1)
            self.obs, self.label = next_obs, int(info.get("expert_action", -1))
        return out

    def close(self) -> None:
        self.env.close()
