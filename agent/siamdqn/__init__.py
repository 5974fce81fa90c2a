"""The project's tracker: NanoTrack's Siamese cue, and a recurrent Q-network deciding how far to believe it.

`SiamDqnTracker` (tracker.py) per frame; the cue (siamese.py); the decisions and their rewards
(decisions.py). The Q-network's weights: `agent/weights/siam_dqn.npz` (docs/tracking.md: how they were made).
"""

from skytrack.agent import WEIGHTS_DIR
from skytrack.agent.boxdqn.qnet import load_weights
from skytrack.agent.siamdqn.decisions import ACTIONS, N_ACTIONS, STATE_SIZE
from skytrack.agent.siamdqn.siamese import SiameseError, SiameseNet
from skytrack.agent.siamdqn.tracker import SiamDqnTracker

WEIGHTS = WEIGHTS_DIR / "siam_dqn.npz"
PRETRAINED = WEIGHTS_DIR / "siam_dqn_pretrained.npz"
REFINE_WEIGHTS = WEIGHTS_DIR / "siam_dqn_refine.npz"  # dqn-refine: with the box refiner's decision

__all__ = [
    "ACTIONS",
    "N_ACTIONS",
    "PRETRAINED",
    "REFINE_WEIGHTS",
    "STATE_SIZE",
    "WEIGHTS",
    "load_weights",
    "SiamDqnTracker",
    "SiameseError",
    "SiameseNet",
]
