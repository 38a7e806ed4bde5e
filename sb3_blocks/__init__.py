"""sb3-blocks: relational reinforcement learning for multi-object manipulation on Stable-Baselines3.

``import sb3_blocks`` registers the ``FetchBlockConstruction_*`` Gymnasium environments.
:func:`load_pretrained` loads a shipped model by name (:func:`pretrained_models` lists them).

The method is that of A. Azize (2021), *Bolts and Nuts of Multi-Object Manipulation using
Relational Reinforcement Learning* (Ecole Polytechnique - InstaDeep), cited in the docstrings
as "Azize 2021, section / table".
"""

from sb3_blocks import envs  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv, make_env
from sb3_blocks.resources import load_pretrained, pretrained_models

__version__ = "0.1.0"

__all__ = ["FetchBlockConstructionEnv", "__version__", "load_pretrained", "make_env", "pretrained_models"]
