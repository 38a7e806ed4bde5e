"""sb3_blocks.training.averaging and ``python -m sb3_blocks.average``: the mean of saved policies."""

from __future__ import annotations

import json

import pytest
import torch
from stable_baselines3 import SAC, TD3

from sb3_blocks.average import main
from sb3_blocks.envs import make_env
from sb3_blocks.evaluation.suite import EvaluationError, load_model, run_episodes
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.averaging import (
    average_models,
    greedy_soup,
    last_checkpoints,
    save_average,
    success_scorer,
)
from tests.training.helpers import ENV1

KWARGS = dict(policy_kwargs=dict(net_arch=[16]), buffer_size=100, learning_starts=10)


def _saved(tmp_path, name, seed, algo=SAC, net_arch=(16,), steps=0):
    model = algo(
        "MultiInputPolicy", make_env(ENV1), seed=seed, **{**KWARGS, "policy_kwargs": {"net_arch": list(net_arch)}}
    )
    model.num_timesteps = steps
    path = tmp_path / f"{name}.zip"
    model.save(path)
    return path, model


def test_average_is_the_elementwise_mean_of_every_float_tensor(tmp_path):
    paths, states = [], []
    for seed in range(3):
        path, model = _saved(tmp_path, f"m{seed}", seed)
        paths.append(path)
        states.append(model.policy.state_dict())
    averaged = average_models(paths).policy.state_dict()
    floats = [name for name, tensor in states[0].items() if torch.is_floating_point(tensor)]
    assert any(name.startswith("actor.") for name in floats) and any(name.startswith("critic.") for name in floats)
    for name in floats:
        expected = (states[0][name].double() + states[1][name].double() + states[2][name].double()) / 3
        torch.testing.assert_close(averaged[name], expected.float(), rtol=0, atol=1e-7)
        assert not torch.equal(averaged[name], states[0][name]) or torch.equal(states[0][name], states[1][name])
    # the saved average loads as a model and acts
    output = save_average(paths, tmp_path / "out" / "avg.zip")
    loaded = load_model(str(output))
    assert isinstance(loaded, SAC)
    env = make_env(ENV1)
    obs, _ = env.reset(seed=0)
    action, _ = loaded.predict(obs, deterministic=True)
    assert action.shape == (4,)
    torch.testing.assert_close(loaded.policy.state_dict()[floats[0]], averaged[floats[0]], rtol=0, atol=0)


def test_averaging_refuses_what_cannot_be_averaged_and_never_overwrites(tmp_path):
    a, _ = _saved(tmp_path, "a", 0)
    b, _ = _saved(tmp_path, "b", 1)
    wide, _ = _saved(tmp_path, "wide", 2, net_arch=(32,))
    td3, _ = _saved(tmp_path, "td3", 3, algo=TD3)
    with pytest.raises(EvaluationError, match="averaging needs two or more models, got 1"):
        average_models([a])
    with pytest.raises(EvaluationError, match=r"wide.zip: .* has shape \(16, 32\)|wide.zip: .* has shape \(32,"):
        average_models([a, wide])
    with pytest.raises(
        EvaluationError, match=r"td3.zip is a \w*TD3 with .*a.zip a \w*SAC with .*average models of one run"
    ):
        average_models([a, td3])
    existing = tmp_path / "existing.zip"
    existing.write_bytes(b"keep me")
    with pytest.raises(EvaluationError, match="existing.zip exists; give another --output or remove it"):
        save_average([a, b], existing)
    assert existing.read_bytes() == b"keep me"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


def test_cli_averages_the_last_complete_checkpoints_of_a_run(tmp_path, capsys):
    run = tmp_path / "run"
    models = []
    for seed, steps in enumerate((100, 200, 300)):
        _, model = _saved(tmp_path, f"c{seed}", seed, steps=steps)
        ckpt.save_checkpoint(run, model, {"stage": 0, "env_id": ENV1}, keep=5, with_buffer=False)
        models.append(model)
    (run / "checkpoints" / "step_000000000400").mkdir()  # incomplete (no manifest): skipped
    assert [p.parent.name for p in last_checkpoints(run, 2)] == ["step_000000000200", "step_000000000300"]
    output = tmp_path / "avg.zip"
    assert main(["--run", str(run), "--last", "2", "--output", str(output)]) == 0
    assert "the mean of 2 models" in capsys.readouterr().out
    name = next(n for n, t in models[0].policy.state_dict().items() if torch.is_floating_point(t))
    expected = (models[1].policy.state_dict()[name] + models[2].policy.state_dict()[name]) / 2
    torch.testing.assert_close(load_model(str(output)).policy.state_dict()[name], expected, rtol=0, atol=1e-7)
    # bad input: one line, exit 2, nothing written
    assert main(["--run", str(run), "--last", "4", "--output", str(tmp_path / "x.zip")]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0
    assert "has 3 complete checkpoint(s), fewer than the 4 asked for" in err
    assert main(["--run", str(run), "--last", "0", "--output", str(tmp_path / "x.zip")]) == 2
    assert "must be >= 1, got 0" in capsys.readouterr().err
    assert main(["--run", str(run), "--output", str(output)]) == 2
    assert "avg.zip exists" in capsys.readouterr().err
    assert not (tmp_path / "x.zip").exists()


def _constant_models(tmp_path, values):
    """Saved models whose first float tensor is filled with each of ``values``."""
    paths = []
    for k, value in enumerate(values):
        _, model = _saved(tmp_path, f"v{k}", k)
        name = next(n for n, t in model.policy.state_dict().items() if torch.is_floating_point(t))
        with torch.no_grad():
            dict(model.policy.named_parameters())[name].fill_(value)
        model.save(tmp_path / f"v{k}.zip")
        paths.append(tmp_path / f"v{k}.zip")
    return paths, name


def test_greedy_soup_ranks_then_keeps_only_the_ingredients_that_do_not_lower_the_score(tmp_path):
    paths, name = _constant_models(tmp_path, [0.0, 1.0, 3.0])
    calls = []

    def score(model):  # the nearer the tensor's value to 0.6, the better
        value = float(model.policy.state_dict()[name].mean())
        calls.append(value)
        return -abs(value - 0.6)

    seen = []
    soup, steps = greedy_soup(paths, score, on_step=seen.append)
    # alone: 0.0 -> -0.6, 1.0 -> -0.4, 3.0 -> -2.4; the soup starts with 1.0, takes 0.0 (mean
    # 0.5: -0.1) and leaves 3.0 out (mean 4/3: -0.73)
    assert [step.path for step in steps] == [str(paths[1]), str(paths[0]), str(paths[2])]
    assert [step.kept for step in steps] == [True, True, False]
    assert [step.members for step in steps] == [1, 2, 2]
    assert [step.own_score for step in steps] == pytest.approx([-0.4, -0.6, -2.4])
    assert [step.score for step in steps] == pytest.approx([-0.4, -0.1, -abs(4 / 3 - 0.6)])
    assert seen == steps
    assert len(calls) == 5  # three alone, two soups
    assert float(soup.policy.state_dict()[name].mean()) == pytest.approx(0.5)
    # the models on disk are left as they were
    assert float(load_model(str(paths[2])).policy.state_dict()[name].mean()) == pytest.approx(3.0)
    # in the order given: no score alone, and a different soup (3.0, 0.0, 1.0 all kept)
    calls.clear()
    soup, steps = greedy_soup([paths[2], paths[0], paths[1]], score, keep_order=True)
    assert [step.own_score for step in steps] == [None, None, None]
    assert [step.kept for step in steps] == [True, True, True]
    assert [step.score for step in steps] == pytest.approx([-2.4, -0.9, -abs(4 / 3 - 0.6)])
    assert len(calls) == 3
    assert float(soup.policy.state_dict()[name].mean()) == pytest.approx(4 / 3)
    # no model helps: the best one alone
    soup, steps = greedy_soup(
        [paths[1], paths[2]], lambda model: -abs(float(model.policy.state_dict()[name].mean()) - 1)
    )
    assert [step.kept for step in steps] == [True, False]
    assert float(soup.policy.state_dict()[name].mean()) == pytest.approx(1.0)
    # a soup to extend: the first two start it (scored once, as their mean 0.5), 3.0 is tried
    calls.clear()
    soup, steps = greedy_soup(paths, score, start=2)
    assert [(step.path, step.own_score, step.kept, step.members) for step in steps] == [
        (str(paths[0]), None, True, 2),
        (str(paths[1]), None, True, 2),
        (str(paths[2]), -2.4, False, 2),
    ]
    assert [step.score for step in steps][:2] == pytest.approx([-0.1, -0.1])
    assert calls == pytest.approx([3.0, 0.5, 4 / 3])  # 3.0 alone (ranking the rest), the start, the trial
    assert float(soup.policy.state_dict()[name].mean()) == pytest.approx(0.5)
    with pytest.raises(EvaluationError, match="a greedy soup needs two or more models, got 1"):
        greedy_soup(paths[:1], score)
    with pytest.raises(EvaluationError, match="the soup's start must be 0 to 2 of the 3 models, got 3"):
        greedy_soup(paths, score, start=3)


def test_averaging_leaves_the_models_averaged_as_they_were_float64_statistics_included(tmp_path):
    # a graph policy's input normaliser keeps float64 statistics; a soup is averaged many
    # times from the same loaded models, so one average must not change them
    from tests.models.helpers import TINY, _her_model

    kwargs = {**TINY, "features_extractor_kwargs": {**TINY["features_extractor_kwargs"], "normalize_input": True}}
    paths = []
    for k in range(2):
        model = _her_model(seed=k, policy_kwargs=kwargs)
        with torch.no_grad():
            model.policy.actor.features_extractor.graph.normalizer.running_mean.fill_(float(k + 1))
        model.save(tmp_path / f"g{k}.zip")
        paths.append(tmp_path / f"g{k}.zip")
    name = "actor.features_extractor.graph.normalizer.running_mean"
    models = [load_model(str(path)) for path in paths]
    assert models[0].policy.state_dict()[name].dtype == torch.float64
    values = []

    def score(model):
        values.append(float(model.policy.state_dict()[name].mean()))
        return values[-1]

    soup, steps = greedy_soup(paths, score, keep_order=True)
    assert values == pytest.approx([1.0, 1.5]) and [step.kept for step in steps] == [True, True]
    assert float(soup.policy.state_dict()[name].mean()) == pytest.approx(1.5)
    first = average_models(paths).policy.state_dict()[name]
    torch.testing.assert_close(average_models(paths).policy.state_dict()[name], first, rtol=0, atol=0)


def test_success_scorer_plays_the_same_seeded_episodes_for_every_model(tmp_path):
    path, model = _saved(tmp_path, "s", 0)
    score = success_scorer(ENV1, 3, seed=7)
    expected = sum(e.success for e in run_episodes(model.policy, make_env(ENV1), 3, 7)) / 3
    assert score(model) == expected
    assert score(load_model(str(path))) == expected
    with pytest.raises(EvaluationError, match="a score needs at least one episode, got 0"):
        success_scorer(ENV1, 0)


def test_cli_greedy_soup_writes_the_soup_and_its_record_and_never_overwrites(tmp_path, capsys):
    a, _ = _saved(tmp_path, "a", 0)
    b, _ = _saved(tmp_path, "b", 1)
    output = tmp_path / "soup.zip"
    argv = ["--models", str(a), str(b), "--output", str(output), "--greedy", ENV1, "--episodes", "2"]
    # an MLP policy cannot be scored on a padded env: one line, nothing written
    assert main([*argv, "--env-kwargs", "max_blocks:2"]) == 2
    err = capsys.readouterr().err
    assert "MultiInputPolicy cannot run on a different number of blocks" in err and err.strip().count("\n") == 0
    assert not output.exists() and not (tmp_path / "soup.json").exists()
    assert main([*argv, "--seed", "5", "--env-kwargs", "distance_threshold:0.06"]) == 0
    out = capsys.readouterr().out
    assert out.count("alone ") == 2 and "a greedy soup of" in out
    record = json.loads((tmp_path / "soup.json").read_text())
    assert record["env"] == ENV1 and record["episodes"] == 2 and record["seed"] == 5
    assert record["env_kwargs"] == ["distance_threshold:0.06"] and record["start"] == 0
    assert [step["path"] for step in record["steps"]][:1] == record["members"][:1]
    assert len(record["steps"]) == 2 and record["steps"][0]["kept"] is True
    assert record["score"] == [step["score"] for step in record["steps"] if step["kept"]][-1]
    assert isinstance(load_model(str(output)), SAC)
    # the record or the soup already there: refused before anything is scored, both kept
    (tmp_path / "soup.json").write_text("keep me")
    output.unlink()
    assert main(argv) == 2
    assert "soup.json exists; give another --output or remove it" in capsys.readouterr().err
    assert (tmp_path / "soup.json").read_text() == "keep me" and not output.exists()
    # greedy options without --greedy
    assert main(["--models", str(a), str(b), "--output", str(tmp_path / "x.zip"), "--keep-order"]) == 2
    err = capsys.readouterr().err
    assert "--keep-order only applies with --greedy ENV_ID" in err and err.strip().count("\n") == 0
    assert main(["--models", str(a), str(b), "--output", str(tmp_path / "x.zip"), "--start", "1"]) == 2
    assert "--start only applies with --greedy ENV_ID" in capsys.readouterr().err
    zero = ["--models", str(a), str(b), "--output", str(tmp_path / "x.zip"), "--greedy", ENV1, "--episodes", "0"]
    assert main(zero) == 2
    assert "a score needs at least one episode, got 0" in capsys.readouterr().err
    assert not (tmp_path / "x.zip").exists()
