"""sb3-blocks: relational reinforcement learning for multi-object manipulation on Stable-Baselines3.

``import sb3_blocks`` registers the ``FetchBlockConstruction_*`` Gymnasium environments.
"""

from sb3_blocks import envs  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv, make_env

__version__ = "0.1.0"

__all__ = ["FetchBlockConstructionEnv", "__version__", "make_env"]
