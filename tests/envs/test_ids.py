"""The id grammar and the registry built from it."""

import gymnasium as gym
import pytest

from sb3_blocks.envs import EnvId, format_env_id, make_env, parse_env_id
from sb3_blocks.envs.ids import CASES, MAX_BLOCKS, REWARD_TYPES
from sb3_blocks.envs.registration import registered_ids, seed_spelling
from tests.envs.helpers import env_id


def test_every_registered_id_round_trips_and_has_its_time_limit():
    """Registry-driven: every id of the table is registered, parses back to its fields and
    carries max_episode_steps = 50 * N and the matching constructor arguments."""
    table = list(registered_ids())
    assert len(table) > 1088
    for fields in table:
        name = format_env_id(fields)
        spec = gym.spec(name)
        assert parse_env_id(name) == fields, name
        assert spec.max_episode_steps == 50 * fields.n_blocks, name
        assert spec.kwargs == fields.env_kwargs(), name


def test_original_family_is_complete():
    count = 0
    for n in range(1, MAX_BLOCKS + 1):
        for reward in REWARD_TYPES:
            for size in (42, 84):
                for stack in (True, False):
                    for case in CASES:
                        name = (
                            f"FetchBlockConstruction_{n}Blocks_{reward}Reward_DictstateObs_{size}Rendersize_"
                            f"{stack}Stackonly_{case}Case-v1"
                        )
                        assert gym.spec(name).max_episode_steps == 50 * n
                        assert gym.spec(seed_spelling(name)).kwargs == gym.spec(name).kwargs
                        count += 1
    assert count == 17 * 4 * 2 * 2 * 4


def test_module_prefixed_id_and_seed_spelling_make():
    env = gym.make(
        "sb3_blocks:FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42RenderSize_"
        "TrueStackonly_PyramidCase-v1"
    )
    assert env.unwrapped.case == "Pyramid"
    assert env.unwrapped.n_blocks_range == (2, 2)
    assert env.spec.max_episode_steps == 100


def test_variant_ids_parse():
    fields = parse_env_id(
        "FetchBlockConstruction_2to5Blocks_SparseReward_DictstateObs_84Rendersize_TrueStackonly_AllCase_7Maxblocks_Simple-v1"
    )
    assert fields == EnvId(
        n_blocks=5,
        n_blocks_min=2,
        max_blocks=7,
        simple_case=True,
        reward_type="Sparse",
        case="All",
        stack_only=True,
        render_size=84,
    )
    assert fields.env_kwargs()["n_blocks"] == (2, 5)


def test_make_env_builds_unregistered_variants():
    env = make_env(env_id(2, max_blocks=7, simple_case=True))
    obs, _ = env.reset(seed=0)
    assert obs["block_mask"].tolist() == [1, 1, 0, 0, 0, 0, 0]


@pytest.mark.parametrize(
    "bad, message",
    [
        ("FetchBlockConstruction_3Blocks", "malformed FetchBlockConstruction id"),
        ("FetchPush-v4", "malformed"),
        (env_id(1).replace("Sparse", "Shaped"), "valid values: Sparse, Incremental, Block1Only, Dense"),
        (env_id(1).replace("Singletower", "Castle"), "valid values: Singletower, Pyramid, Multitower, All"),
        (env_id(1).replace("Dictstate", "Image"), "valid values: Dictstate"),
        (env_id(1).replace("1Blocks", "18Blocks"), "must be an integer in 1..17"),
        (env_id(1).replace("1Blocks", "0Blocks"), "must be an integer in 1..17"),
        (env_id(1).replace("FalseStackonly", "MaybeStackonly"), "valid values: True, False"),
        (env_id(1).replace("-v1", "-v2"), "valid: v1"),
        (env_id(4).replace("Case-v1", "Case_3Maxblocks-v1"), "max_blocks (3) must be >="),
        (env_id(1).replace("Case-v1", "Case_Simple-v1"), "needs at least 2 blocks"),
        (env_id(1).replace("1Blocks", "3to2Blocks"), "smaller to a larger"),
    ],
)
def test_bad_ids_name_what_to_fix(bad, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_env_id(bad)
    with pytest.raises(ValueError):
        make_env(bad)
