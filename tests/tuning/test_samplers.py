"""Trial -> hyperparameters: the search space, what is sampled when, and the merge into the entry."""

import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.her import HerReplayBuffer

optuna = pytest.importorskip("optuna")

from sb3_blocks.models import GraphFeaturesExtractor, GraphSACPolicy  # noqa: E402
from sb3_blocks.training.config import ConfigError, resolve  # noqa: E402
from sb3_blocks.tuning import samplers  # noqa: E402
from sb3_blocks.tuning.samplers import DEFAULT_SPACE, FloatRange, SearchSpace  # noqa: E402
from tests.tuning import TINY_GRAPH  # noqa: E402

GRAPH_ENTRY = resolve(
    {
        **TINY_GRAPH,
        "policy_kwargs": "dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=16, negative_slope=0.1, "
        "backend='dense'), optimizer_kwargs=dict(fused=True))",
    },
    SAC,
)
# A plain SB3 policy with our extractor: the case rl-zoo3's sampler breaks.
EXTRACTOR_ENTRY = resolve(
    {
        **TINY_GRAPH,
        "policy": "MultiInputPolicy",
        "policy_kwargs": "dict(net_arch=[16], features_extractor_class=GraphFeaturesExtractor, "
        "features_extractor_kwargs=dict(embed_dim=16, activation_fn=nn.Tanh))",
    },
    SAC,
)
PLAIN_ENTRY = resolve({"policy": "MultiInputPolicy", "policy_kwargs": "dict(net_arch=[16])"}, SAC)


def sampled(entry, space=None, seed=0):
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=seed))
    trial = study.ask()
    params = samplers.sample(trial, space or SearchSpace(), entry)
    assert params == trial.params
    return params


def test_graph_policy_samples_every_parameter_and_merges_into_the_configured_kwargs():
    params = sampled(GRAPH_ENTRY)
    assert set(params) == set(samplers.PARAMS)
    merged = samplers.apply(params, GRAPH_ENTRY)
    assert merged["policy"] is GraphSACPolicy
    kwargs = merged["policy_kwargs"]
    assert kwargs["net_arch"] == [16] and kwargs["optimizer_kwargs"] == {"fused": True}
    extractor = kwargs["features_extractor_kwargs"]
    assert extractor["negative_slope"] == 0.1 and extractor["backend"] == "dense"  # kept
    for name in samplers.GRAPH_PARAMS:
        assert extractor[name] == params[name]
    assert merged["replay_buffer_class"] is HerReplayBuffer
    assert merged["replay_buffer_kwargs"] == {
        "n_sampled_goal": params["n_sampled_goal"],
        "goal_selection_strategy": params["goal_selection_strategy"],
    }
    for name in ("learning_rate", "gamma", "tau", "batch_size", "train_freq"):
        assert merged[name] == params[name]
    assert merged["gradient_steps"] == max(1, round(params["gradient_ratio"] * params["train_freq"]))
    # the entry itself is untouched
    assert GRAPH_ENTRY["policy_kwargs"]["features_extractor_kwargs"] == {
        "embed_dim": 16,
        "negative_slope": 0.1,
        "backend": "dense",
    }


def test_a_custom_extractor_on_a_plain_policy_survives_the_merge():
    params = sampled(EXTRACTOR_ENTRY, seed=3)
    assert set(samplers.GRAPH_PARAMS) <= set(params)
    kwargs = samplers.apply(params, EXTRACTOR_ENTRY)["policy_kwargs"]
    assert kwargs["features_extractor_class"] is GraphFeaturesExtractor
    assert kwargs["features_extractor_kwargs"]["activation_fn"] is torch.nn.Tanh
    assert kwargs["features_extractor_kwargs"]["embed_dim"] == params["embed_dim"]


def test_her_and_graph_parameters_only_where_the_entry_uses_them():
    params = sampled(PLAIN_ENTRY)
    assert set(params) == set(samplers.ALGO_PARAMS)
    merged = samplers.apply(params, PLAIN_ENTRY)
    assert merged["policy_kwargs"] == {"net_arch": [16]} and "replay_buffer_kwargs" not in merged


def test_critic_graph_kwargs_get_the_sampled_graph_too():
    entry = resolve(
        {
            **TINY_GRAPH,
            "policy_kwargs": "dict(critic_graph_kwargs=dict(embed_dim=32, pooling='max', shared_rounds=True))",
        },
        SAC,
    )
    params = {"embed_dim": 16, "pooling": "sum"}
    critic = samplers.apply(params, entry)["policy_kwargs"]["critic_graph_kwargs"]
    assert critic == {"embed_dim": 16, "pooling": "sum", "shared_rounds": True}


def test_gradient_ratio_follows_the_configured_train_freq_when_that_is_not_sampled():
    assert samplers.apply({"gradient_ratio": 0.5}, {"train_freq": 8})["gradient_steps"] == 4
    assert samplers.apply({"gradient_ratio": 0.5}, {})["gradient_steps"] == 1
    assert samplers.changed_keys({"gradient_ratio": 0.5, "pooling": "max", "n_sampled_goal": 1}) == [
        "gradient_steps",
        "replay_buffer_kwargs",
        "policy_kwargs",
    ]


def test_tpe_samples_the_same_space_without_dynamic_choices():
    study = optuna.create_study(
        direction="maximize", sampler=optuna.samplers.TPESampler(n_startup_trials=2, multivariate=True, seed=0)
    )
    for i in range(5):
        trial = study.ask()
        params = samplers.sample(trial, SearchSpace(), GRAPH_ENTRY)
        assert params["embed_dim"] % params["heads"] == 0
        study.tell(trial, float(i))


def test_space_file_changes_removes_and_ranges(tmp_path):
    path = tmp_path / "space.yml"
    path.write_text(
        "batch_size: [1024, 2048]\npooling: null\nlearning_rate: {low: 1.0e-4, high: 1.0e-3, log: true}\ntau: 0.02\n"
    )
    space = SearchSpace.from_file(str(path))
    assert space.dimensions["batch_size"] == [1024, 2048]
    assert "pooling" not in space.dimensions
    assert space.dimensions["learning_rate"] == FloatRange(1e-4, 1e-3, log=True)
    assert space.dimensions["tau"] == [0.02]
    assert space.dimensions["gamma"] == DEFAULT_SPACE["gamma"]
    assert "pooling" not in sampled(GRAPH_ENTRY, space)
    assert SearchSpace.from_mapping(space.to_dict()).dimensions == space.dimensions


@pytest.mark.parametrize(
    "data, message",
    [
        ({"batchsize": [16]}, "unknown search-space parameter 'batchsize'"),
        ({"gamma": []}, "non-empty list"),
        ({"batch_size": [0]}, "positive integer"),
        ({"heads": [3]}, "16 is not divisible by 3"),
        ({"learning_rate": {"low": 1e-3, "high": 1e-4}}, "low <= high"),
        ({"learning_rate": {"low": 0.0, "high": 1e-3, "log": True}}, "low > 0"),
        ({"learning_rate": {"low": 1e-4}}, "keys low, high"),
        ({"pooling": [["mean"]]}, "must be a bool, number or string"),
    ],
)
def test_bad_spaces_say_what_is_wrong(data, message):
    with pytest.raises(ConfigError, match=message):
        SearchSpace.from_mapping(data)


def test_space_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        SearchSpace.from_file(str(tmp_path / "missing.yml"))
    bad = tmp_path / "bad.yml"
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must map parameter names"):
        SearchSpace.from_file(str(bad))
    bad.write_text("a: [\n")
    with pytest.raises(ConfigError, match="malformed YAML"):
        SearchSpace.from_file(str(bad))


def test_apply_rejects_unknown_parameters():
    with pytest.raises(ConfigError, match=r"unknown trial parameter\(s\) \['ent_coef'\]"):
        samplers.apply({"ent_coef": 0.1}, GRAPH_ENTRY)


@pytest.mark.parametrize(
    "network, readout, expected",
    [
        ("gatv2", None, {"embed_dim", "heads", "n_rounds", "layer_norm", "pooling", "normalize_input"}),
        ("deepset", None, {"embed_dim", "n_rounds", "layer_norm", "pooling", "normalize_input"}),
        ("graph_network", "global", {"embed_dim", "n_rounds", "layer_norm", "normalize_input"}),
        ("graph_network", "nodes", {"embed_dim", "n_rounds", "layer_norm", "pooling", "normalize_input"}),
    ],
)
def test_only_the_graph_parameters_the_network_takes_are_sampled(network, readout, expected):
    extractor = {"network": network, **({"readout": readout} if readout else {})}
    entry = resolve({"policy": "GraphPolicy", "policy_kwargs": {"features_extractor_kwargs": extractor}}, SAC)
    names = set(samplers.active_params(SearchSpace(), entry)) & set(samplers.GRAPH_PARAMS)
    assert names == expected
