"""sb3_blocks.training.averaging and ``python -m sb3_blocks.average``: the mean of saved policies."""

from __future__ import annotations

import pytest
import torch
from stable_baselines3 import SAC, TD3

from sb3_blocks.average import main
from sb3_blocks.envs import make_env
from sb3_blocks.evaluation.suite import EvaluationError, load_model
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.averaging import average_models, last_checkpoints, save_average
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
