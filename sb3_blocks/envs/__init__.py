"""FetchBlockConstruction environments on Gymnasium + MuJoCo.

Importing this package registers every id of :mod:`sb3_blocks.envs.registration`.
"""

from sb3_blocks.envs.construction import FetchBlockConstructionEnv
from sb3_blocks.envs.ids import CASES, MAX_BLOCKS, REWARD_TYPES, EnvId, format_env_id, parse_env_id
from sb3_blocks.envs.registration import build_env, check_env_id, make_env, register_envs, registered_ids
from sb3_blocks.envs.robot import FetchBlocksBaseEnv

register_envs()

__all__ = [
    "CASES",
    "MAX_BLOCKS",
    "REWARD_TYPES",
    "EnvId",
    "FetchBlockConstructionEnv",
    "FetchBlocksBaseEnv",
    "build_env",
    "check_env_id",
    "format_env_id",
    "make_env",
    "parse_env_id",
    "register_envs",
    "registered_ids",
]
