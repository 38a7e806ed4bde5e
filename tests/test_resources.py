"""Shipped files: config lookup order, pretrained models by name, and a wheel that trains."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3 import SAC

import sb3_blocks
from sb3_blocks import resources
from sb3_blocks.evaluate import main as evaluate_main
from sb3_blocks.evaluation import load_model
from sb3_blocks.train import main as train_main
from sb3_blocks.training.trainer import HYPERPARAMS_DIR
from tests.envs.helpers import make

ROOT = Path(__file__).resolve().parents[1]
FIRST_STAGE_ENV = (
    "FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1"
)
#: -params for a tiny, fast run with the shipped sac.yml (graph policy, HER).
TINY = [
    "-params",
    "learning_starts:100",
    "batch_size:16",
    "buffer_size:1000",
    "policy_kwargs:dict(net_arch=[16],features_extractor_kwargs=dict(embed_dim=8,heads=1,n_rounds=1))",
]


# ------------------------------------------------------------------ config lookup
def test_checkout_hyperparams_come_first_and_an_existing_path_wins(tmp_path, monkeypatch):
    assert HYPERPARAMS_DIR == ROOT / "hyperparams"
    assert resources.config_file(None, "sac.yml") == str(ROOT / "hyperparams" / "sac.yml")
    mine = tmp_path / "mine.yml"
    mine.write_text("default: {}\n")
    assert resources.config_file(str(mine), "sac.yml") == str(mine)
    # The README's relative paths also work from another folder (and after a pip install).
    monkeypatch.chdir(tmp_path)
    found = resources.config_file("hyperparams/curriculum/first_stage.yml", "curriculum/paper.yml")
    assert Path(found) == ROOT / "hyperparams" / "curriculum" / "first_stage.yml"
    # A path that is nowhere comes back unchanged, for the reader's "not found" error.
    assert resources.config_file("hyperparams/nope.yml", "sac.yml") == "hyperparams/nope.yml"


def test_outside_a_checkout_the_installed_package_data_is_used(tmp_path, monkeypatch):
    checkout = tmp_path / "checkout"
    (checkout / "sb3_blocks").mkdir(parents=True)
    (checkout / "hyperparams").mkdir()
    (checkout / "hyperparams" / "sac.yml").write_text("default: {}\n")
    (checkout / "setup.cfg").write_text("[metadata]\n")
    monkeypatch.setattr(resources, "_CHECKOUT", checkout)
    assert resources.hyperparams_dir() == checkout / "hyperparams"
    (checkout / "setup.cfg").unlink()  # e.g. site-packages: not a checkout
    assert resources.hyperparams_dir() == resources._PACKAGE_DATA / "hyperparams"
    assert (resources.hyperparams_dir() / "curriculum" / "paper.yml").is_file()
    assert set(resources.pretrained_models()) >= {"first_stage", "in_gripper_carry"}


# ------------------------------------------------------------- pretrained models
def test_every_models_folder_with_a_model_zip_is_a_pretrained_model():
    expected = sorted(p.parent.name for p in (ROOT / "models").glob("*/model.zip"))
    assert expected and list(sb3_blocks.pretrained_models()) == expected
    assert sb3_blocks.pretrained_models()["first_stage"] == ROOT / "models" / "first_stage" / "model.zip"


def test_load_pretrained_by_name_is_the_committed_model():
    model = sb3_blocks.load_pretrained("first_stage")
    assert isinstance(model, SAC) and model.num_timesteps == 190_000
    reference = load_model(str(ROOT / "models" / "first_stage" / "model.zip"))
    for (name, a), b in zip(model.policy.state_dict().items(), reference.policy.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    obs, _ = make(1, reward_type="Block1Only").reset(seed=3)
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, reference.predict(obs, deterministic=True)[0])


def test_an_unknown_name_is_a_one_line_error_listing_the_names(tmp_path, capsys):
    with pytest.raises(resources.ResourceError, match=r"unknown pretrained model 'nope'; available: first_stage, "):
        sb3_blocks.load_pretrained("nope")
    assert train_main(["-f", str(tmp_path), "--env", FIRST_STAGE_ENV, "-i", "nope", "-n", "10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "available: " + ", ".join(sb3_blocks.pretrained_models()) in err
    assert not (tmp_path / "sac").exists()
    args = ["--model", "nope", "--env", FIRST_STAGE_ENV, "--output", str(tmp_path / "ev")]
    assert evaluate_main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown pretrained model 'nope'" in err and "first_stage" in err
    # A path-like argument stays a path, with the loader's own error.
    assert train_main(["-f", str(tmp_path), "--env", FIRST_STAGE_ENV, "-i", "dir/nope.zip", "-n", "10"]) == 2
    assert "trained agent not found: dir/nope.zip" in capsys.readouterr().err


def test_an_existing_file_wins_over_a_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "first_stage").mkdir()
    assert resources.model_argument("first_stage") == "first_stage"
    assert resources.model_argument("in_gripper_carry") == str(ROOT / "models" / "in_gripper_carry" / "model.zip")
    # The README's models/ paths work from any folder too.
    readme_path = "models/first_stage/model.zip"
    assert resources.model_argument(readme_path) == str(ROOT / "models" / "first_stage" / "model.zip")
    assert resources.model_argument("models/nope/model.zip") == "models/nope/model.zip"


def test_train_starts_from_a_pretrained_name(tmp_path):
    code = train_main(
        [
            "-f",
            str(tmp_path),
            "--env",
            FIRST_STAGE_ENV,
            "-i",
            "first_stage",
            "-n",
            "60",
            "--verbose",
            "0",
            "-params",
            "buffer_size:1000",
        ]
    )
    assert code == 0
    (run,) = (tmp_path / "sac").iterdir()
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["trained_agent"] == str(ROOT / "models" / "first_stage" / "model.zip")
    # 60 steps, fewer than learning_starts: no update, so the run's model is the pretrained one.
    trained = load_model(str(run / "model.zip"))
    for a, b in zip(
        trained.policy.state_dict().values(), sb3_blocks.load_pretrained("first_stage").policy.state_dict().values()
    ):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")  # the heartbeat thread
def test_evaluate_takes_a_pretrained_name_and_reports_each_env(tmp_path, capsys):
    out = tmp_path / "ev"
    env2 = FIRST_STAGE_ENV.replace("1Blocks", "2Blocks")
    args = ["--model", "first_stage", "--env", FIRST_STAGE_ENV, env2, "--episodes", "1", "--seeds", "0"]
    assert evaluate_main([*args, "--output", str(out), "--progress-interval", "0.01"]) == 0
    lines = capsys.readouterr().out.splitlines()
    finished = [line for line in lines if "success" in line]
    assert [line.split()[:2] for line in finished] == [["[1/2]", FIRST_STAGE_ENV], ["[2/2]", env2]]
    assert any(line.startswith("[1/2]") and "running for" in line for line in lines)  # an env takes more than 0.01 s
    results = json.loads((out / "results.json").read_text())
    assert results["model"] == str(ROOT / "models" / "first_stage" / "model.zip")
    assert [r["env"] for r in results["results"]] == [FIRST_STAGE_ENV, env2]


# --------------------------------------------------------------------- the wheel
def test_the_wheel_ships_configs_and_models_and_trains_outside_the_checkout(tmp_path):
    """``pip wheel`` + ``pip install --target`` into a folder outside the checkout, then a
    tiny ``python -m sb3_blocks.train`` from an empty folder with only that folder on the path."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    wheels, target, work = tmp_path / "wheels", tmp_path / "site", tmp_path / "empty"
    work.mkdir()
    pip = [sys.executable, "-m", "pip"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(ROOT)],
        check=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    (wheel,) = wheels.glob("sb3_blocks-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for shipped in (ROOT / "hyperparams").rglob("*.yml"):
        assert f"sb3_blocks/_data/hyperparams/{shipped.relative_to(ROOT / 'hyperparams')}" in names
    for name in resources.pretrained_models():
        assert f"sb3_blocks/_data/models/{name}/model.zip" in names
    subprocess.run([*pip, "install", "--no-deps", "-q", "--target", str(target), str(wheel)], check=True, env=env)
    env["PYTHONPATH"] = str(target)
    where = subprocess.run(
        [sys.executable, "-c", "import sb3_blocks; print(sb3_blocks.__file__, *sb3_blocks.pretrained_models())"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert where[0].startswith(str(target)) and where[1:] == list(resources.pretrained_models())
    result = subprocess.run(
        [sys.executable, "-m", "sb3_blocks.train", "-n", "300", *TINY],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    run = work / "logs" / "sac" / "paper_1"
    assert (run / "model.zip").is_file() and (run / "stage_history.json").is_file()
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["conf_file"].startswith(str(target)) and config["n_timesteps"] == 300
    assert f"done at step 300: {Path('logs/sac/paper_1')}" in result.stdout
