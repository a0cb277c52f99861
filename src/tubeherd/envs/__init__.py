"""tubeherd as a Gymnasium environment (the ``[gym]`` extra): ``tubeherd/TubeHerd-v0``.

::

    import gymnasium as gym

    env = gym.make("tubeherd.envs:tubeherd/TubeHerd-v0", scenario="demo")
    obs, info = env.reset(seed=0)

Importing this module registers the id (Gymnasium 1.x has no plugin loading of its own:
the ``"tubeherd.envs:"`` prefix imports it on the way). The package also declares the id
under the ``gymnasium.envs`` entry-point group, for tools that look there.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError:  # pragma: no cover - exercised by a test with gymnasium hidden
    raise ImportError("tubeherd.envs needs Gymnasium: pip install 'tubeherd[gym]'") from None

from tubeherd.envs.env import STAGE_TABLES, TubeHerdEnv
from tubeherd.envs.observation import ObservationEncoder
from tubeherd.envs.policies import Episode, MPCPolicy, RandomPolicy, rollout
from tubeherd.envs.reward import TERMS, Reward, RewardWeights, log_return
from tubeherd.envs.scenes import ObjectPlacement, SceneSource, scene_source

__all__ = [
    "ENV_ID",
    "STAGE_TABLES",
    "TERMS",
    "Episode",
    "MPCPolicy",
    "ObjectPlacement",
    "ObservationEncoder",
    "RandomPolicy",
    "Reward",
    "RewardWeights",
    "SceneSource",
    "TubeHerdEnv",
    "log_return",
    "register_envs",
    "rollout",
    "scene_source",
]

#: The environment's id.
ENV_ID = "tubeherd/TubeHerd-v0"


def register_envs() -> None:
    """Register :data:`ENV_ID` with Gymnasium (done on import; again is harmless)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="tubeherd.envs.env:TubeHerdEnv")


register_envs()
