"""benchmarks/fresh_critics.py keeps a model's actor and alpha and gives it new critics."""

import copy

import gymnasium as gym
import pytest
import torch

from sb3_blocks.models import GraphSAC
from sb3_blocks.models.algorithms import load_networks
from tests.benchmarks.helpers import load_script
from tests.models.helpers import TINY


def test_the_actor_alpha_and_adam_moments_are_kept_and_the_critics_are_new(tmp_path, capsys):
    script = load_script("fresh_critics")
    # a copy: SB3 adds keys (use_sde) to the policy_kwargs it is given, and TINY is shared
    trained = GraphSAC(
        "GraphPolicy", gym.make(script.ENV, max_blocks=3), policy_kwargs=copy.deepcopy(TINY), buffer_size=400, seed=0
    )
    trained.learn(300)  # learning_starts 100: 200 updates move actor, critics and alpha
    trained.save(tmp_path / "trained.zip")
    assert script.main([str(tmp_path / "trained.zip"), str(tmp_path / "fresh.zip")]) == 0
    fresh = load_networks(GraphSAC, tmp_path / "fresh.zip")
    for name, value in trained.actor.state_dict().items():
        assert torch.equal(fresh.actor.state_dict()[name], value), name
    assert torch.equal(fresh.log_ent_coef, trained.log_ent_coef) and fresh.actor.optimizer.state_dict()["state"]
    differ = [not torch.equal(fresh.critic.state_dict()[k], v) for k, v in trained.critic.state_dict().items()]
    assert sum(differ) > len(differ) // 2, "most critic tensors are new"
    assert fresh.critic.optimizer.state_dict()["state"] == {}, "the critics' Adam moments start empty"
    assert fresh.policy_kwargs == trained.policy_kwargs
    # an existing output is a one-line error and is not touched
    before = (tmp_path / "fresh.zip").read_bytes()
    with pytest.raises(SystemExit):
        script.main([str(tmp_path / "trained.zip"), str(tmp_path / "fresh.zip")])
    assert "fresh.zip exists; give a new path" in capsys.readouterr().err
    assert (tmp_path / "fresh.zip").read_bytes() == before
