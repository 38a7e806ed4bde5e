"""Checkpoints: round trip of the full state, atomicity, pruning, corruption."""

import json

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.training import checkpoint as ckpt
from tests.envs.helpers import make
from tests.training.helpers import ENV1


def tiny_model(seed=0):
    env = make(1, reward_type="Incremental")
    return SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2),
        learning_starts=60,
        batch_size=16,
        buffer_size=1000,
        policy_kwargs=dict(net_arch=[16]),
        seed=seed,
        device="cpu",
    )


def optimizer_states(model):
    return {
        "actor": model.actor.optimizer.state_dict(),
        "critic": model.critic.optimizer.state_dict(),
        "ent": model.ent_coef_optimizer.state_dict(),
    }


def assert_same_optimizer_state(a, b):
    for name in a:
        assert a[name]["param_groups"] == b[name]["param_groups"], name
        assert a[name]["state"].keys() == b[name]["state"].keys(), name
        for key, state in a[name]["state"].items():
            for field, value in state.items():
                torch.testing.assert_close(value, b[name]["state"][key][field], rtol=0, atol=0)


def test_round_trip_restores_alpha_optimizers_and_replay(tmp_path):
    model = tiny_model()
    model.learn(150)
    state = {"stage": 2, "env_id": ENV1, "history": [{"stage": 0}]}
    path = ckpt.save_checkpoint(tmp_path, model, state)
    assert path.name == "step_000000000150"
    manifest = ckpt.read_manifest(path)
    assert manifest["num_timesteps"] == 150 and manifest["stage"] == 2
    assert set(manifest["files"]) == {"model.zip", "replay_buffer.pkl", "state.json"}
    assert ckpt.read_state(path) == state

    loaded = SAC.load(path / "model.zip", env=make(1, reward_type="Incremental"), device="cpu")
    loaded.load_replay_buffer(path / "replay_buffer.pkl")
    assert loaded.num_timesteps == 150
    torch.testing.assert_close(loaded.log_ent_coef, model.log_ent_coef, rtol=0, atol=0)
    assert_same_optimizer_state(optimizer_states(model), optimizer_states(loaded))
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert loaded.replay_buffer.size() == model.replay_buffer.size() == 150
    for key in ("observation", "achieved_goal", "desired_goal"):
        np.testing.assert_array_equal(
            loaded.replay_buffer.observations[key][:150], model.replay_buffer.observations[key][:150]
        )
    np.testing.assert_array_equal(loaded.replay_buffer.actions[:150], model.replay_buffer.actions[:150])


def test_keeps_the_last_k_and_finds_the_latest_complete(tmp_path):
    model = tiny_model()
    paths = []
    for steps in (70, 70, 70):
        model.learn(steps, reset_num_timesteps=False)
        paths.append(ckpt.save_checkpoint(tmp_path, model, {"stage": 0, "env_id": ENV1}, keep=2))
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == [p.name for p in paths[1:]]
    assert ckpt.latest_checkpoint(tmp_path) == paths[2]
    # A damaged newest checkpoint is skipped; a half-written one (no manifest) too.
    with open(paths[2] / "model.zip", "r+b") as file:
        file.truncate(100)
    assert ckpt.latest_checkpoint(tmp_path) == paths[1]
    with pytest.raises(ckpt.CheckpointError, match="does not match its manifest"):
        ckpt.read_manifest(paths[2])
    (paths[1] / "manifest.json").unlink()
    assert ckpt.latest_checkpoint(tmp_path) is None
    with pytest.raises(ckpt.CheckpointError, match="incomplete"):
        ckpt.read_manifest(paths[1])


def test_leftover_temporary_folders_are_ignored_and_cleaned(tmp_path):
    model = tiny_model()
    model.learn(70)
    stale = tmp_path / "checkpoints" / ".tmp-killed"
    stale.mkdir(parents=True)
    (stale / "model.zip").write_bytes(b"partial")
    assert ckpt.latest_checkpoint(tmp_path) is None
    path = ckpt.save_checkpoint(tmp_path, model, {"stage": 0, "env_id": ENV1})
    assert not stale.exists()
    assert ckpt.latest_checkpoint(tmp_path) == path
    json.loads((path / "manifest.json").read_text())
