"""The flight policy's training run, as one typed object: `skytrack train` offers each field as a flag
(its help is the field's docstring), and training reads nothing else. No torch here, so the CLI's start
stays light."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from skytrack.agent import WEIGHTS_DIR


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
    """render and track at this fraction of the camera's 640x480 (observations are normalised, so the policy
    flies at any size)"""
    setup: str = "hot"
    """how each reset reaches its set-up point: "hot" starts there in the air, "fly" takes off and flies there
    (env.SETUPS)"""
    approach: str = "behind"
    """where each reset's set-up point is: "behind" the target at the standoff, facing its way, or "anywhere"
    around it, facing it, drawn per episode (env.APPROACHES)"""
    seed: int = 1
    """seeds Python, NumPy, torch and the worlds"""
    total_timesteps: int = 200_000
    """environment steps (camera frames) over all environments"""
    num_envs: int = 2
    """environments stepped in parallel (one actor process each when more than one)"""
    actor_steps: int = 128
    """steps each actor flies per round with the weights it got at the round's start (the learner learns
    meanwhile)"""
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
    """the demonstrator: "pid", the PID visual servo (it sees what the agent sees), or "follow", a privileged
    teacher that follows the true target (simulation only); DQfD's large-margin loss keeps its action ahead"""
    base: str | None = None
    """a base controller the policy adds to: "pid", the PID visual servo, whose command the actions' offset
    (bounded, leaking back to zero) is added to: a residual policy (env.BASES); none: the actions step the
    command itself, as in the seed"""
    expert_margin_weight: float = 1.0
    """weight of that margin loss against the TD loss"""
    expert_steps: int = 0
    """for this many first steps the expert flies (its actions, with epsilon's random ones): DQfD's
    demonstrations"""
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
    address: str | None = None
    """Ray cluster to spread the actors over, HEAD:6379 (none: RAY_ADDRESS, or a local Ray for this run)"""

    def __post_init__(self) -> None:
        for name in ("total_timesteps", "num_envs", "actor_steps", "buffer_size", "seq_len", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("start_e", "end_e", "exploration_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")
        if not (self.episode_s > 0 and self.image_scale > 0 and self.learning_rate > 0):
            raise ValueError("episode_s, image_scale and learning_rate must be positive")


@dataclass
class TrackerArgs:
    """The box-action DQN tracker's training run; `skytrack train-cf-tracker` offers these fields as flags."""

    pretrain_sequences: int = 240
    """rendered sequences for supervised pretraining"""
    rl_sequences: int = 120
    """rendered sequences for deep Q-learning after it"""
    test_sequences: int = 40
    """held-out sequences (other seeds) for the AUC figures"""
    frames: int = 60
    """frames per sequence (10 a second)"""
    epochs: int = 30
    """pretraining passes (the best on held-out states is kept)"""
    expert_mix: float = 0.7
    """during data collection, the share of expert actions (the rest are random)"""
    extra_rollouts: int = 3
    """per frame, short labelled rollouts from a perturbed start"""
    window: int = 32
    """steps per pretraining window"""
    batch: int = 32
    """windows per gradient step"""
    lr: float = 1e-3
    """pretraining learning rate"""
    rl_lr: float = 2.5e-4
    """Q-learning learning rate"""
    gamma: float = 0.9
    """discount factor"""
    start_e: float = 0.2
    """epsilon at the start of Q-learning"""
    end_e: float = 0.02
    """epsilon at its end"""
    buffer: int = 100_000
    """replay memory capacity, steps"""
    learning_starts: int = 2000
    """steps before Q-learning's updates start"""
    train_frequency: int = 4
    """steps between gradient steps"""
    target_sync: int = 500
    """updates between target-network syncs"""
    double: bool = True
    """Double DQN targets"""
    expert_margin_weight: float = 1.0
    """DQfD: keep the expert's margin during Q-learning (0: plain DQN)"""
    seed: int = 0
    """seed of the sequences, the exploration and the network's initialisation"""
    threads: int = 2
    """torch threads for the network's training"""
    out: Path = WEIGHTS_DIR / "tracker_dqn.npz"
    """where the weights go (the pretrained-only weights and a .json report beside)"""
    pretrained: Path | None = None
    """skip pretraining: Q-learning from these weights (e.g. a run's tracker_dqn_pretrained.npz)"""
    loose: float = 1.0
    """grow each training sequence's boxes by its own factor, 1 to this, per axis (benchmark annotators'
    looser boxes; 1: the renderer's tight truth)"""

    def __post_init__(self) -> None:
        if self.loose < 1.0:
            raise ValueError(f"loose must be at least 1, got {self.loose}")
        for name in ("pretrain_sequences", "rl_sequences", "test_sequences", "frames", "epochs", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")


@dataclass
class SiamTrackerArgs:
    """The Siamese tracker's training run; `skytrack train-tracker` offers these fields as flags."""

    data: Path | None = None
    """folder of real training clips (OTB, UAV123 or VisDrone layout); never the evaluation clips"""
    sim_sequences: int = 120
    """rendered sequences (seeds from `seed`)"""
    frames: int = 60
    """frames per rendered sequence (10 a second)"""
    strides: tuple[int, ...] = (1, 2)
    """each real clip is run at these frame strides"""
    expert_mixes: tuple[float, ...] = (0.5, 0.0)
    """pretraining data: one run per sequence and mix, deciding as the expert with this probability (else
    mostly follow)"""
    ce_weight: float = 0.1
    """pretraining: weight of the cross-entropy on the expert's decision beside the reward regression"""
    epochs: int = 40
    """pretraining passes (the best on held-out streams is kept)"""
    window: int = 24
    """frames per pretraining window"""
    batch: int = 32
    """windows per gradient step"""
    lr: float = 1e-3
    """pretraining learning rate"""
    rl_passes: int = 1
    """Q-learning passes over all sequences after pretraining (0: none)"""
    rl_lr: float = 1e-4
    """Q-learning learning rate"""
    gamma: float = 0.5
    """discount factor (pretraining regresses the one-frame rewards: gamma 0)"""
    val_sequences: int = 30
    """rendered validation sequences (seeds from seed + 5000) that choose between the pretrained and the
    Q-learned weights"""
    start_e: float = 0.1
    """epsilon at the start of Q-learning"""
    end_e: float = 0.02
    """epsilon at its end"""
    buffer: int = 50_000
    """replay memory (transitions)"""
    target_sync: int = 500
    """updates between target-network syncs"""
    train_frequency: int = 4
    """environment steps per update"""
    expert_margin_weight: float = 0.1
    """DQfD's large-margin loss on the expert's decision, beside the TD loss"""
    seed: int = 0
    """seed of the rendered sequences, the exploration and the network's initialisation"""
    threads: int = 2
    """torch threads"""
    refine: bool = False
    """with the box refiner's decision too (dqn-refine): follow, and report the refiner's reading of the
    target's edges"""
    out: Path = WEIGHTS_DIR / "siam_dqn.npz"
    """the weights (siam_dqn_pretrained.npz and a .json report beside; with --refine and this default:
    siam_dqn_refine.npz)"""
