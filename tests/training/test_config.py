"""Hyperparameter files, overrides and their errors."""

import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.training.config import (
    ConfigError,
    check_keys,
    evaluate_string,
    load_file,
    parse_overrides,
    resolve,
    select_entry,
)
from sb3_blocks.training.trainer import HYPERPARAMS_DIR


def test_shipped_sac_file_resolves_to_sb3_objects():
    data = load_file(str(HYPERPARAMS_DIR / "sac.yml"))
    entry = select_entry(
        data, "FetchBlockConstruction_3Blocks_SparseReward_DictstateObs_42Rendersize_TrueStackonly_PyramidCase-v1"
    )
    resolved = resolve(entry, SAC)
    from sb3_blocks.models import GraphSACPolicy

    assert resolved["policy"] is GraphSACPolicy
    assert resolved["replay_buffer_class"] is HerReplayBuffer
    assert resolved["replay_buffer_kwargs"] == {"n_sampled_goal": 4, "goal_selection_strategy": "future"}
    assert resolved["learning_rate"] == 1e-3 and resolved["batch_size"] == 256
    assert resolved["policy_kwargs"]["net_arch"] == [64, 64, 64]
    resolve(select_entry(load_file(str(HYPERPARAMS_DIR / "sac_gpu.yml")), "x"), SAC)


def test_env_entry_overrides_default(tmp_path):
    path = tmp_path / "h.yml"
    path.write_text("default:\n  batch_size: 64\n  gamma: 0.9\nMyEnv-v0:\n  gamma: 0.5\n")
    data = load_file(str(path))
    assert select_entry(data, "MyEnv-v0") == {"batch_size": 64, "gamma": 0.5}
    assert select_entry(data, "Other-v0") == {"batch_size": 64, "gamma": 0.9}


def test_python_config_can_name_classes(tmp_path):
    path = tmp_path / "conf.py"
    path.write_text(
        "from torch import nn\n"
        "hyperparams = {'default': dict(policy_kwargs=dict(net_arch=[8], activation_fn=nn.Tanh))}\n"
    )
    entry = select_entry(load_file(str(path)), "x")
    assert resolve(entry, SAC)["policy_kwargs"]["activation_fn"] is torch.nn.Tanh


def test_overrides_are_evaluated_like_rl_zoo3():
    assert parse_overrides(["learning_rate:3e-4", "policy_kwargs:dict(net_arch=[16])", "x:abc"]) == {
        "learning_rate": 3e-4,
        "policy_kwargs": {"net_arch": [16]},
        "x": "abc",
    }
    assert evaluate_string("__import__('os')") == "__import__('os')"  # no builtins: stays a string
    with pytest.raises(ConfigError, match="must look like key:value"):
        parse_overrides(["batch_size=3"])


def test_unknown_key_names_the_closest_valid_one():
    with pytest.raises(
        ConfigError, match="unknown hyperparameter 'lerning_rate' for SAC; did you mean 'learning_rate'"
    ):
        check_keys({"lerning_rate": 1e-3}, SAC)


@pytest.mark.parametrize(
    "text, message",
    [
        ("default: [1, 2\n", "malformed YAML"),
        ("- 1\n- 2\n", "must map env ids"),
    ],
)
def test_malformed_files(tmp_path, text, message):
    path = tmp_path / "bad.yml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_file(str(path))


def test_missing_file_and_bad_policy(tmp_path):
    with pytest.raises(ConfigError, match="hyperparameter file not found"):
        load_file(str(tmp_path / "nope.yml"))
    with pytest.raises(ConfigError, match="unknown policy 'Graf'"):
        resolve({"policy": "Graf"}, SAC)
    with pytest.raises(ConfigError, match="cannot import policy"):
        resolve({"policy": "no.such.Policy"}, SAC)
