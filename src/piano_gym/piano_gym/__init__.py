"""Gymnasium and PettingZoo environments of the piano mover (docs/gym.md).

`import piano_gym` registers `piano/PianoMover-v0` (Gymnasium 1.x loads no plugin entry points, so the
import is what registers it; `gymnasium.make("piano_gym:piano/PianoMover-v0")` imports it for you).
`gymnasium.make_vec(..., vectorization_mode="vector_entry_point")` gives PianoMoverVectorEnv.
"""

import gymnasium

from .env import PianoMoverEnv
from .observation import LAYOUT, OBS_SIZE
from .parallel import PianoMoverParallelEnv
from .vector import PianoMoverVectorEnv

ENV_ID = "piano/PianoMover-v0"

__all__ = ["ENV_ID", "LAYOUT", "OBS_SIZE", "PianoMoverEnv", "PianoMoverParallelEnv", "PianoMoverVectorEnv"]

if ENV_ID not in gymnasium.registry:
    # No max_episode_steps here: the env truncates itself (its max_episode_steps option), so no TimeLimit.
    gymnasium.register(id=ENV_ID, entry_point="piano_gym.env:PianoMoverEnv",
                       vector_entry_point="piano_gym.vector:PianoMoverVectorEnv")
