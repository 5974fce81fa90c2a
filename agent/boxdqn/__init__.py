"""The project's own tracker: box actions chosen by a recurrent Deep Q-Network (ADNet's action set).

Per frame the tracker computes, once, two generic appearance cues that it
adapts online to the target, so that nothing in them is specific to the
simulator's look:

- a discriminative correlation filter (multi-channel, DSST's closed form) over
  gradient-orientation, brightness and colour-opponent cells, learnt from the
  target's cells only (the window around them masked out) and evaluated in a
  search window around the last box at three scales: a response map per scale;
- a colour model: the probability that a pixel's colour belongs to the target
  rather than its surroundings (histograms of the box and of a ring around it).

The box starts at the filter's best scale, where its response merged with the
colour model's (Staple's merge) peaks; then the Q-network (LSTM 64 -> Dense 32
relu -> one Q value per action) moves it with the seed's actions (left, right,
up, down, the same moves twice as far, scale up, scale down, stop) until it
stops or has taken MAX_STEPS. Its input is only what those cues say around the
current box (the three response maps sampled on a 5x5 grid of action steps,
the colour evidence of each action's outcome, where the global peak lies) and
the recent actions, so the network trained on simulator sequences sees the
same kind of numbers on real footage. With `refine` (tracker `dqn`), the box
reported is the box refiner's reading of the target's edges around the box the
tracker goes on from (boxdqn.refiner: a small network trained on simulator
crops, used in a sequence only when its check on the first frame passes). With
`scale` (tracker `dqn-scale`, instead of the refiner), a
scale filter (DSST's, one per axis) then sets the width and height of the box
where it stands, so that the box follows the target's size and aspect (a car
turning, a person seen ever more obliquely; ADNet's scale actions keep the
aspect): it scores higher on the benchmarks but loses the car more often in
closed-loop flight, so it is not the default. When the filter's peak-to-sidelobe
ratio, or its peak against the peak's running mean, says the target is lost, the box stays where the
target was last seen, the models stop adapting, and re-detection searches windows on a ring around it (wider
with every lost frame) until a clear peak of the target's colours reappears.

Inference is NumPy only (the weights are an .npz of the trained networ

Where each part lives: `actions` (the box actions and their expert), `features`
(the search window's crop and cell features), `appearance` (the correlation
filter and colour model: a frame's cues), `colour` (the colour model's
arithmetic), `state` (the Q-network's input), `qnet` (its NumPy inference),
`redetection` (the search once the target is lost), `scale_filter`, `adaptation`,
`refiner`, and `tracker`, which runs them per frame.
"""

from skytrack.agent.boxdqn.actions import (
    ACTIONS,
    HISTORY,
    MAX_STEPS,
    N_ACTIONS,
    STOP,
    apply_action,
    apply_actions,
    expert_action,
)
from skytrack.agent.boxdqn.appearance import Appearance, FrameCues
from skytrack.agent.boxdqn.features import GRID, PATCH, cell_features, crop, features
from skytrack.agent.boxdqn.qnet import PRETRAINED, WEIGHTS, NumpyQNet, load_weights
from skytrack.agent.boxdqn.scale_filter import ScaleModel
from skytrack.agent.boxdqn.state import STATE_SIZE, state
from skytrack.agent.boxdqn.tracker import DqnTracker

__all__ = [
    "ACTIONS",
    "HISTORY",
    "MAX_STEPS",
    "N_ACTIONS",
    "STOP",
    "apply_action",
    "apply_actions",
    "expert_action",
    "Appearance",
    "FrameCues",
    "GRID",
    "PATCH",
    "cell_features",
    "crop",
    "features",
    "PRETRAINED",
    "WEIGHTS",
    "NumpyQNet",
    "load_weights",
    "ScaleModel",
    "STATE_SIZE",
    "state",
    "DqnTracker",
]
