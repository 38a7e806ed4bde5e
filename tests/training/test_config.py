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
    network_of,
    parse_overrides,
    resolve,
    select_entry,
    with_network,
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


def test_with_network_sets_the_core_and_keeps_the_other_policy_kwargs():
    entry = select_entry(load_file(str(HYPERPARAMS_DIR / "sac.yml")), "any-env-id", "sac.yml")
    assert network_of(entry) == "gatv2"
    changed = with_network(entry, "deepset")
    assert network_of(changed) == "deepset" and network_of(entry) == "gatv2"  # the entry is not modified
    kwargs = changed["policy_kwargs"]
    assert kwargs["net_arch"] == [64, 64, 64] and kwargs["optimizer_kwargs"] == {"fused": True}
    assert kwargs["features_extractor_kwargs"] == {"normalize_input": True, "network": "deepset"}
    assert {k: v for k, v in changed.items() if k != "policy_kwargs"} == {
        k: v for k, v in entry.items() if k != "policy_kwargs"
    }
    assert with_network(entry, None) == entry
    # MultiInputPolicy with our extractor (e.g. TD3) takes a network too.
    td3 = {"policy": "MultiInputPolicy", "policy_kwargs": "dict(features_extractor_class=GraphFeaturesExtractor)"}
    assert with_network(td3, "mhsa")["policy_kwargs"]["features_extractor_kwargs"] == {"network": "mhsa"}


def test_with_network_drops_the_settings_the_new_core_does_not_take_and_says_so():
    entry = {"policy": "GraphPolicy", "policy_kwargs": "dict(features_extractor_kwargs=dict(heads=2, embed_dim=32))"}
    with pytest.warns(UserWarning, match=r"network 'deepset' does not take heads=2 .*: dropped"):
        changed = with_network(entry, "deepset")
    assert changed["policy_kwargs"]["features_extractor_kwargs"] == {"embed_dim": 32, "network": "deepset"}
    # mhsa has heads: nothing is dropped.
    kept = with_network(entry, "mhsa")["policy_kwargs"]["features_extractor_kwargs"]
    assert kept == {"heads": 2, "embed_dim": 32, "network": "mhsa"}


@pytest.mark.parametrize(
    "entry, network, message",
    [
        ({"policy": "GraphPolicy"}, "gcn", "unknown network 'gcn'; valid: gatv2, deepset, mhsa, graph_network, mlp"),
        ({"policy": "MultiInputPolicy"}, "deepset", "network 'deepset' needs the graph policy"),
        ({}, "deepset", "needs the graph policy"),
        ({"policy": "GraphPolicy", "policy_kwargs": "[16]"}, "deepset", "policy_kwargs must be a dict"),
    ],
)
def test_with_network_errors(entry, network, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        with_network(entry, network)
