"""Behaviour cloning on demonstrated steps: the demonstration index, the Q-filtered loss, and
GraphSAC's bc_coef (sb3_blocks.models.demos)."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import DictReplayBufferSamples

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.wrappers import ScriptedTakeover
from sb3_blocks.models import GraphSAC
from sb3_blocks.models.demos import DemoIndex, q_filtered_bc_loss
from sb3_blocks.train import main
from tests.training.helpers import ENV1, cli_args

HER = dict(n_sampled_goal=2, goal_selection_strategy="future", copy_info_dict=True)


def takeover_env(probability=1.0):
    inner = gym.wrappers.TimeLimit(FetchBlockConstructionEnv(n_blocks=1, reward_type="Incremental"), 50)
    return ScriptedTakeover(inner, probability=probability, stall_steps=5, noise=0.0)


def model(steps=200, buffer_kwargs=HER, probability=1.0, **kwargs):
    """A tiny GraphSAC whose first ``steps`` steps only collect (the script takes over from
    the 6th step of every episode)."""
    return GraphSAC(
        "MultiInputPolicy",
        takeover_env(probability),
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=buffer_kwargs,
        learning_starts=steps,
        buffer_size=1000,
        batch_size=32,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        device="cpu",
        **kwargs,
    )


def scripted_flags(buffer, stored):
    return np.array([bool(info.get("scripted")) for info in buffer.infos[:stored, 0]])


def demo_distance(m):
    """Mean squared distance of the actor's deterministic action to every stored demonstrated one."""
    m.demo_index.sync(m.replay_buffer)
    rows = np.flatnonzero(m.demo_index.mask[:, 0])
    demos = m.replay_buffer._get_real_samples(rows, np.zeros_like(rows), None)
    with torch.no_grad():
        return float((m.actor(demos.observations, deterministic=True) - demos.actions).pow(2).sum(1).mean())


def test_the_index_marks_the_scripts_steps_as_stored_and_after_a_reload(tmp_path):
    m = model(steps=230, bc_coef=1.0)
    m.learn(230)  # collection only: every step recorded as it was stored
    buffer = m.replay_buffer
    flags = scripted_flags(buffer, 230)
    assert 0.5 < flags.mean() < 1.0, "the script takes over from the 6th step of each episode"
    m.demo_index.sync(buffer)  # the buffer followed already: no rebuild
    np.testing.assert_array_equal(m.demo_index.mask[:230, 0], flags)
    assert not m.demo_index.mask[230:].any() and m.demo_index.count == flags.sum()
    valid = m.demo_index.valid()
    assert len(valid) < flags.sum(), "the unfinished last episode cannot be sampled"
    assert set(valid) <= set(np.flatnonzero(flags))
    m.save_replay_buffer(tmp_path / "buffer.pkl")
    m.load_replay_buffer(tmp_path / "buffer.pkl")
    rebuilt = DemoIndex()
    rebuilt.sync(m.replay_buffer)
    np.testing.assert_array_equal(rebuilt.mask, m.demo_index.mask)


def test_demonstrated_batches_hold_only_demonstrated_steps_with_their_real_goals():
    m = model(steps=230, bc_coef=1.0)
    m.learn(230)
    m.demo_index.sync(m.replay_buffer)
    demos = m.demo_index.sample(64)
    buffer = m.replay_buffer
    rows = np.flatnonzero(m.demo_index.mask[:, 0] & (buffer.ep_length[:, 0] > 0))
    stored = {tuple(np.round(buffer.actions[r, 0], 5)) for r in rows}
    assert all(tuple(np.round(a, 5)) in stored for a in demos.actions.numpy())
    goals = {tuple(np.round(buffer.observations["desired_goal"][r, 0], 5)) for r in rows}
    assert all(tuple(np.round(g, 5)) in goals for g in demos.observations["desired_goal"].numpy())


def test_an_index_with_no_demonstrations_samples_none():
    m = model(steps=120, bc_coef=1.0, probability=0.0)
    m.learn(120)
    m.demo_index.sync(m.replay_buffer)
    assert m.demo_index.count == 0 and m.demo_index.sample(8) is None


class FixedActor:
    """mu(s) = 0 for every state."""

    def __call__(self, observations, deterministic=False):
        return torch.zeros(len(observations["x"]), 2, requires_grad=True)


def quadratic_critic(observations, actions):
    """Two critics, Q = -|a - t|^2 and Q - 1, with the best action t = observations["x"]."""
    q = -(actions - observations["x"]).pow(2).sum(1, keepdim=True)
    return q, q - 1


def test_the_q_filter_keeps_the_demonstrations_the_critic_prefers():
    best = torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.5, 0.5], [1.0, 1.0]])
    demo_actions = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.5, 0.5], [-1.0, -1.0]])
    demos = DictReplayBufferSamples({"x": best}, demo_actions, {"x": best}, torch.zeros(4, 1), torch.zeros(4, 1))
    term = q_filtered_bc_loss(FixedActor(), quadratic_critic, demos, coef=2.0)
    # Q(demo) > Q(0) for rows 0 and 2 only; squared distances to 0 are 1 and 0.5
    assert term.kept == pytest.approx(0.5)
    assert term.loss.item() == pytest.approx(2.0 * (1.0 + 0.5) / 4)
    unfiltered = q_filtered_bc_loss(FixedActor(), quadratic_critic, demos, coef=2.0, q_filter=False)
    assert unfiltered.kept == 1.0
    assert unfiltered.loss.item() == pytest.approx(2.0 * (1.0 + 1.0 + 0.5 + 2.0) / 4)


def test_bc_pulls_the_actor_to_the_demonstrated_actions_and_is_logged():
    distances = {}
    for coef in (0.0, 5.0):
        m = model(steps=230, bc_coef=coef, bc_q_filter=False, learning_rate=3e-3)
        m.learn(530)  # 300 updates
        distances[coef] = demo_distance(m)
        if coef:
            m.train(1, 32)
            logged = m.logger.name_to_value
            assert logged["train/bc_demos"] == m.demo_index.count > 0
            assert logged["train/bc_kept"] == 1.0 and logged["train/bc_loss"] > 0
    assert distances[5.0] < 0.5 * distances[0.0], distances


def test_bc_settings_are_saved_and_the_index_is_not(tmp_path):
    m = model(steps=230, bc_coef=0.5, bc_batch_size=16, bc_q_filter=False)
    m.learn(260)
    m.save(tmp_path / "model.zip")
    data, _, _ = load_from_zip_file(tmp_path / "model.zip")
    assert (data["bc_coef"], data["bc_batch_size"], data["bc_q_filter"]) == (0.5, 16, False)
    assert "demo_index" not in data
    loaded = GraphSAC.load(tmp_path / "model.zip", env=takeover_env())
    assert (loaded.bc_coef, loaded.bc_batch_size, loaded.bc_q_filter) == (0.5, 16, False)
    assert loaded.demo_index.count == 0  # rebuilt from the buffer's infos when it trains


def test_bad_bc_settings_and_buffers_are_one_line_errors():
    with pytest.raises(ValueError, match=r"bc_coef must be a number >= 0 \(0 turns behaviour cloning off\), got -1"):
        model(bc_coef=-1)
    with pytest.raises(ValueError, match="bc_batch_size must be a positive integer, got 0"):
        model(bc_coef=1.0, bc_batch_size=0)
    without_infos = model(steps=120, buffer_kwargs=dict(n_sampled_goal=2), bc_coef=1.0)
    with pytest.raises(ValueError, match="needs a HerReplayBuffer with copy_info_dict=True.*copy_info_dict=False"):
        without_infos.learn(140)
    sb3_step = model(steps=120, bc_coef=1.0)
    sb3_step.fast_train = False
    with pytest.raises(ValueError, match="bc_coef=1.0 needs GraphSAC's own step: set model.fast_train = True"):
        sb3_step.learn(140)


def test_the_cli_stores_infos_when_bc_is_on(tmp_path, capsys):
    args = cli_args(tmp_path, "--env", ENV1, "-n", "150", "--verbose", "1", "-params", "bc_coef:1.0")
    assert main(args) == 0
    assert "copy_info_dict): bc_coef > 0 reads which transitions were demonstrated" in capsys.readouterr().out
    (run,) = [p.parent for p in (tmp_path / "logs").rglob("model.zip") if p.parent.name.endswith("_1")]
    data, _, _ = load_from_zip_file(run / "model.zip")
    assert data["replay_buffer_kwargs"]["copy_info_dict"] is True and data["bc_coef"] == 1.0
