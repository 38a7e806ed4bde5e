"""Cloning the pick-and-place script (sb3_blocks.training.imitation, ``python -m sb3_blocks.imitate``)."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from stable_baselines3.common.utils import LinearSchedule

from sb3_blocks.envs.scripted import PickAndPlaceScript
from sb3_blocks.imitate import main
from sb3_blocks.models import GraphSAC, GraphSACPolicy
from sb3_blocks.models.teacher import SCRIPT_CLIP, gaussian_kl, script_actions
from sb3_blocks.train import main as train
from sb3_blocks.training.config import evaluate_string as evaluate
from sb3_blocks.training.imitation import (
    DemonstrationBuffer,
    actor_average,
    clone_script,
    collect_policy_states,
    collect_script_states,
    drop_velocities,
    script_labels,
    use_average,
    velocity_mask,
)
from tests.envs.helpers import env_id
from tests.models.helpers import TINY, _her_model
from tests.training.helpers import write_conf

torch.set_num_threads(1)

E2 = env_id(2, reward_type="Incremental", stack_only=True)
TINY_BLIND = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], ignore_velocities=True))


def refused(capsys, argv, message):
    """``imitate`` with ``argv`` exits 2 with ``message`` on stderr."""
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_the_states_are_the_noisy_scripts_episodes_in_order():
    env = gym.make(E2)
    states, solved = collect_script_states(env, episodes=2, noise=0.2, seed=7)
    assert set(states) == set(env.observation_space.spaces)
    assert all(value.dtype == np.float32 and len(value) == 200 for value in states.values())  # 2 x 100 steps
    first, _ = env.reset(seed=7)
    np.testing.assert_allclose(states["observation"][0], first["observation"], rtol=1e-6)
    second, _ = env.reset(seed=8)
    np.testing.assert_allclose(states["observation"][100], second["observation"], rtol=1e-6)
    again, solved_again = collect_script_states(gym.make(E2), episodes=2, noise=0.2, seed=7)
    assert solved == solved_again and all(np.array_equal(states[key], again[key]) for key in states)
    noiseless, _ = collect_script_states(gym.make(E2), episodes=1, noise=0.0, seed=7)
    assert not np.array_equal(noiseless["observation"][50], states["observation"][50]), "the noise changed nothing"
    with pytest.raises(ValueError, match="episodes must be a positive integer, got 0"):
        collect_script_states(env, episodes=0)
    with pytest.raises(ValueError, match="noise must be >= 0"):
        collect_script_states(env, episodes=1, noise=-0.1)


def test_the_policys_states_are_its_own_seeded_samples():
    env = gym.make(E2)
    model = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY)
    states, solved = collect_policy_states(env, model, episodes=2, seed=3)
    assert len(states["observation"]) == 200 and solved == 0.0
    np.testing.assert_allclose(states["observation"][100], env.reset(seed=4)[0]["observation"], rtol=1e-6)
    again, _ = collect_policy_states(env, model, episodes=2, seed=3)
    assert np.array_equal(again["observation"], states["observation"]), "the samples are not seeded"
    greedy, _ = collect_policy_states(env, model, episodes=1, seed=3, deterministic=True)
    assert not np.array_equal(greedy["observation"][:100], states["observation"][:100])


def test_the_labels_are_the_noiseless_funnel_scripts_actions():
    states, _ = collect_script_states(gym.make(E2), episodes=1, noise=0.3, seed=0)
    mean, log_std = script_labels(states, chunk=33)  # chunks that do not divide the 100 states
    expected = script_actions(PickAndPlaceScript(funnel=True), {k: torch.as_tensor(v) for k, v in states.items()})
    torch.testing.assert_close(torch.tanh(mean), expected.clamp(-SCRIPT_CLIP, SCRIPT_CLIP))
    assert mean.shape == log_std.shape == (100, 4)
    plain, _ = script_labels(states, "script")
    assert not torch.allclose(plain, mean), "the two scripts label alike"


def test_cloning_pulls_the_actor_to_the_labels_and_checks_its_arguments():
    env = gym.make(E2)
    states, _ = collect_script_states(env, episodes=3, seed=0)
    labels = script_labels(states)
    model = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY_BLIND, learning_rate=3e-3)
    observations = {key: torch.as_tensor(value) for key, value in states.items()}

    def kl() -> float:
        with torch.no_grad():
            mean, log_std, _ = model.actor.get_action_dist_params(observations)
        return float(gaussian_kl(labels[0], labels[1], mean, log_std).mean())

    def error() -> float:  # of the deterministic action
        with torch.no_grad():
            return float((model.actor(observations, deterministic=True) - torch.tanh(labels[0])).abs().mean())

    before, error_before = kl(), error()
    logged = []
    records = clone_script(
        model, states, labels, updates=600, batch_size=64, log_every=200, on_log=lambda *r: logged.append(r)
    )
    assert kl() < 0.8 * before and error() < 0.8 * error_before, (before, kl(), error_before, error())
    assert [step for step, _ in records] == [200, 400, 600] and logged == records
    assert not model.actor.training, "the actor is left in evaluation mode"
    with pytest.raises(ValueError, match="updates must be a positive integer, got 0"):
        clone_script(model, states, labels, updates=0)
    with pytest.raises(ValueError, match="299 labels for 300 states"):
        clone_script(model, states, (labels[0][1:], labels[1][1:]), updates=1)


def test_the_demonstration_buffer_holds_the_scripted_episodes_as_her_episodes():
    env = gym.make(E2)
    demos = DemonstrationBuffer(env, 250)
    actions = []
    hook = demos.add

    def add(*transition):  # the executed actions, to compare with the stored ones
        actions.append(np.asarray(transition[1], dtype=np.float32))
        hook(*transition)

    states, _ = collect_script_states(env, episodes=2, seed=0, noise=0.2, on_step=add)
    buffer = demos.buffer
    assert buffer.size() == 200 and buffer.pos == 200
    np.testing.assert_array_equal(buffer.observations["observation"][:200, 0].astype(np.float32), states["observation"])
    stored = buffer.observations["observation"][:200, 0]
    np.testing.assert_array_equal(buffer.next_observations["observation"][:99, 0], stored[1:100])
    np.testing.assert_array_equal(buffer.actions[:200, 0], np.stack(actions))
    # two HER episodes of 100 steps, each ending at the time limit (no terminal state for the TD target)
    assert set(buffer.ep_length[:200, 0]) == {100} and list(buffer.ep_start[[0, 99, 100, 199], 0]) == [0, 0, 100, 100]
    assert buffer.timeouts[[99, 199], 0].all() and not buffer.timeouts[:99, 0].any()
    assert buffer.dones[[99, 199], 0].all() and buffer.dones[:200, 0].sum() == 2
    assert all(info["scripted"] for info in buffer.infos[:200, 0])
    with pytest.raises(
        ValueError, match="the demonstration buffer is full \\(250 transitions\\); give it a larger size"
    ):
        collect_script_states(env, episodes=1, seed=2, on_step=demos.add)
    with pytest.raises(ValueError, match="the buffer's size must be a positive integer, got 0"):
        DemonstrationBuffer(env, 0)


def test_velocity_dropout_fits_the_same_states_at_rest():
    mask = velocity_mask(10 + 15 * 2)
    assert np.flatnonzero(mask).tolist() == [5, 6, 7, 8, 9, *range(19, 25), *range(34, 40)]
    with pytest.raises(ValueError, match="an observation of 41 entries is not 10 \\+ 15 x block slots"):
        velocity_mask(41)
    env = gym.make(E2)
    states, _ = collect_script_states(env, episodes=1, seed=0)
    labels = script_labels(states)
    moving = np.abs(states["observation"][:, mask]).max(axis=1) > 0
    assert moving.mean() > 0.9, "the script's states move"
    at_rest = dict(states, observation=np.where(mask, 0.0, states["observation"]).astype(np.float32))
    rows = torch.tensor([True, False])
    dropped = drop_velocities(torch.as_tensor(states["observation"][:2]), rows, torch.as_tensor(mask))
    np.testing.assert_array_equal(dropped.numpy(), np.stack([at_rest["observation"][0], states["observation"][1]]))

    def fit(observations, dropout):
        model = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY, learning_rate=3e-3)
        clone_script(model, observations, labels, 20, 32, velocity_dropout=dropout)
        return model.actor.state_dict()

    # a share of 1 fits every state at rest: the same fit as on the states put at rest by hand
    dropped_fit, at_rest_fit, plain_fit = fit(states, 1.0), fit(at_rest, 0.0), fit(states, 0.0)
    for key, value in dropped_fit.items():
        torch.testing.assert_close(value, at_rest_fit[key], msg=lambda m, key=key: f"{key}: {m}")
    assert not torch.equal(dropped_fit["mu.weight"], plain_fit["mu.weight"])
    with pytest.raises(ValueError, match="velocity_dropout must be in \\[0, 1\\], got 1.5"):
        clone_script(
            _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY), states, labels, 1, velocity_dropout=1.5
        )


def test_a_fit_in_parts_follows_one_schedule_and_keeps_the_average_of_every_step():
    env = gym.make(E2)
    states, _ = collect_script_states(env, episodes=1, seed=0)
    labels = script_labels(states)
    model = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY, learning_rate=3e-3)
    average = actor_average(model, 0.5)
    expected = {name: value.detach().clone() for name, value in model.actor.named_parameters()}
    rates = []

    def step(*_: object) -> None:  # after each update: the actor's weights into the hand-kept average
        rates.append(model.actor.optimizer.param_groups[0]["lr"])
        for name, value in model.actor.named_parameters():  # the first update's weights start it
            expected[name] = value.detach().clone() if len(rates) == 1 else 0.5 * expected[name] + 0.5 * value.detach()

    schedule = LinearSchedule(1e-3, 1e-4, 1.0)
    for done in (0, 3):
        clone_script(
            model,
            states,
            labels,
            3,
            32,
            log_every=1,
            on_log=step,
            learning_rate=schedule,
            done=done,
            total=6,
            average=average,
        )
    # the rate falls linearly over the 6 updates of the two calls: 1e-3 at the first, 1e-3 - 5/6 * 9e-4 at the last
    assert rates == pytest.approx([1e-3 - k / 6 * 9e-4 for k in range(6)])
    averaged = dict(average.module.named_parameters())
    for name, value in expected.items():
        torch.testing.assert_close(averaged[name], value, msg=lambda m, name=name: f"{name}: {m}")
    last = {key: value.clone() for key, value in model.actor.state_dict().items()}
    assert not torch.equal(averaged["mu.weight"], last["mu.weight"]), "the average is not the last weights"
    previous = use_average(model, average)
    torch.testing.assert_close(model.actor.mu.weight, averaged["mu.weight"])
    assert all(torch.equal(previous[key], last[key]) for key in last), "use_average returns the weights it replaced"
    with pytest.raises(ValueError, match="updates 3 to 6 are outside the fit's 5"):
        clone_script(model, states, labels, 3, done=3, total=5)
    with pytest.raises(ValueError, match=r"the average's decay must be in \[0, 1\), got 1.0"):
        actor_average(model, 1.0)


def test_the_cli_saves_the_averaged_actor_with_the_decayed_rate(tmp_path, capsys):
    kwargs = "dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=16, n_rounds=1, heads=4))"
    args = ["--env", E2, "--episodes", "1", "--updates", "40", "--eval-every", "20", "--eval-episodes", "0"]
    args += ["--policy-kwargs", kwargs, "--learning-rate", "3e-3"]
    assert main([*args, "--output", str(tmp_path / "plain.zip")]) == 0
    assert main([*args, "--ema", "0.9", "--output", str(tmp_path / "ema.zip")]) == 0
    decayed = ["--final-learning-rate", "3e-4", "--output", str(tmp_path / "decayed.zip")]
    assert main([*args, *decayed]) == 0
    fresh = GraphSAC(GraphSACPolicy, gym.make(E2), policy_kwargs=evaluate(kwargs), seed=0, buffer_size=1)
    plain, ema, slow = (GraphSAC.load(tmp_path / f"{n}.zip", device="cpu") for n in ("plain", "ema", "decayed"))
    start = fresh.actor.mu.weight
    # the same fit (the average does not change the updates), but ema.zip holds the average: nearer the start
    moved = (plain.actor.mu.weight - start).norm()
    assert (ema.actor.mu.weight - start).norm() < 0.9 * moved, "ema.zip holds the averaged weights"
    assert not torch.equal(ema.actor.mu.weight, plain.actor.mu.weight)
    assert slow.actor.optimizer.param_groups[0]["lr"] == pytest.approx(3e-3 - 39 / 40 * 2.7e-3)
    assert json.loads((tmp_path / "ema.json").read_text())["args"]["ema"] == 0.9
    refused(capsys, [*args, "--ema", "1", "--output", str(tmp_path / "other.zip")], "--ema must be in [0, 1), got 1.0")
    refused(
        capsys,
        [*args, "--final-learning-rate", "0", "--output", str(tmp_path / "other.zip")],
        "--final-learning-rate must be > 0, got 0.0",
    )
    refused(
        capsys,
        [*args, "--velocity-dropout", "-0.1", "--output", str(tmp_path / "other.zip")],
        "--velocity-dropout must be in [0, 1], got -0.1",
    )
    assert not (tmp_path / "other.zip").exists()


def test_the_cli_writes_a_model_that_train_can_start_from_and_never_overwrites(tmp_path, capsys):
    output = tmp_path / "clone.zip"
    kwargs = (
        "dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=16, n_rounds=1, heads=4, ignore_velocities=True))"
    )
    args = ["--env", E2, "--episodes", "2", "--updates", "30", "--eval-every", "20", "--eval-episodes", "1"]
    dagger = ["--dagger-rounds", "1", "--dagger-episodes", "1", "--dagger-updates", "10"]
    assert main([*args, *dagger, "--policy-kwargs", kwargs, "--output", str(output)]) == 0
    record = json.loads((tmp_path / "clone.json").read_text())
    # 2 scripted episodes, then one of the actor's own: 3 x 100 states, fitted for 30 + 10 updates
    assert record["states"] == 300 and [step for step, _ in record["evaluations"]] == [20, 30, 40]
    assert record["kl"][-1][0] == 40
    assert [(r["round"], r["states"], r["at_update"]) for r in record["dagger_rounds"]] == [(1, 300, 30)]
    loaded = GraphSAC.load(output, device="cpu")
    assert loaded.actor.features_extractor.graph.ignore_velocities
    # a run with the same policy_kwargs starts from it (its actor's weights) and trains on
    conf = write_conf(tmp_path, policy="GraphPolicy", policy_kwargs=kwargs, n_timesteps=150)
    assert (
        train(["-f", str(tmp_path / "logs"), "-conf", str(conf), "--env", E2, "-i", str(output), "--verbose", "0"]) == 0
    )
    (run,) = (tmp_path / "logs" / "sac").iterdir()
    assert yaml.safe_load((run / "config.yml").read_text())["trained_agent"] == str(output)
    started = GraphSAC.load(run / "model.zip", env=gym.make(E2), device="cpu")
    assert started.actor.features_extractor.graph.ignore_velocities
    # the clone and its scripted transitions as a replay buffer: a SAC run starts with both
    buffer = tmp_path / "demos.pkl"
    both = ["--output", str(tmp_path / "both.zip"), "--replay-buffer", str(buffer), "--buffer-size", "400"]
    assert main([*args, "--policy-kwargs", kwargs, *both]) == 0
    conf = write_conf(tmp_path, policy="GraphPolicy", policy_kwargs=kwargs, n_timesteps=100, learning_starts=0)
    logs = ["-f", str(tmp_path / "logs2"), "-conf", str(conf), "--env", E2, "--verbose", "0"]
    assert train([*logs, "-i", str(tmp_path / "both.zip"), "--replay-buffer", str(buffer), "--save-freq", "100"]) == 0
    (run,) = (tmp_path / "logs2" / "sac").iterdir()
    (checkpoint,) = (run / "checkpoints").iterdir()
    carried = pickle.loads((checkpoint / "replay_buffer.pkl").read_bytes())
    # the 200 scripted transitions, then the run's own: 99 at the step-100 checkpoint (SB3 calls the
    # callbacks, which write it, before it stores the step's transition)
    assert carried.size() == 299 and all(info.get("scripted") for info in carried.infos[:200, 0])
    assert not any(info.get("scripted") for info in carried.infos[200:299, 0])
    size = output.stat().st_size
    refused(
        capsys,
        [*args, "--policy-kwargs", kwargs, "--output", str(output)],
        "clone.zip exists; give another --output or remove it",
    )
    assert output.stat().st_size == size
    refused(
        capsys,
        [*args, "--teacher", "robot", "--output", str(tmp_path / "other.zip")],
        "--teacher must be one of script, script:funnel, got 'robot'",
    )
    refused(
        capsys,
        [*args, "--policy-kwargs", "[16]", "--output", str(tmp_path / "other.zip")],
        "--policy-kwargs must be a dict, got '[16]'",
    )
    refused(
        capsys,
        [*args, "--dagger-rounds", "-1", "--output", str(tmp_path / "other.zip")],
        "--dagger-rounds must be >= 0, got -1",
    )
    refused(
        capsys,
        [*args, "--eval-env-kwargs", "crowded", "--output", str(tmp_path / "other.zip")],
        "env kwarg override 'crowded' must look like key:value",
    )
    other = ["--output", str(tmp_path / "other.zip"), "--replay-buffer"]
    refused(capsys, [*args, *other, str(buffer)], "demos.pkl exists; give another --output or remove it")
    refused(
        capsys,
        [*args, *other, str(tmp_path / "b.pkl"), "--buffer-size", "150"],
        "--buffer-size 150 cannot hold the 2 scripted episodes (200 transitions)",
    )
    refused(
        capsys,
        [*args, "--output", str(tmp_path / "other.zip"), "--buffer-size", "150"],
        "--buffer-size needs --replay-buffer",
    )
    assert not (tmp_path / "other.zip").exists()
