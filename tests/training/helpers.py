"""Tiny configurations shared by the training tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Optional

import pytest
import yaml

from sb3_blocks.train import main
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.curriculum import Curriculum
from sb3_blocks.training.trainer import TrainArgs, Trainer, start

ENV1 = "FetchBlockConstruction_1Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1"
ENV2 = "FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1"

TINY: Dict[str, Any] = {
    "n_timesteps": 400,
    "policy": "MultiInputPolicy",
    "learning_starts": 120,
    "batch_size": 16,
    "buffer_size": 3000,
    "replay_buffer_class": "HerReplayBuffer",
    "replay_buffer_kwargs": "dict(n_sampled_goal=2, goal_selection_strategy='future')",
    "policy_kwargs": "dict(net_arch=[16])",
}


def write_conf(folder: Path, **overrides: Any) -> Path:
    path = folder / "tiny.yml"
    path.write_text(yaml.safe_dump({"default": {**TINY, **overrides}}))
    return path


def write_curriculum(folder: Path, stages: List[Dict[str, Any]], **options: Any) -> Path:
    path = folder / "curriculum.yml"
    path.write_text(yaml.safe_dump({"stages": stages, **options}))
    return path


def cli_args(tmp_path: Path, *extra: str) -> List[str]:
    return ["-f", str(tmp_path / "logs"), "-conf", str(write_conf(tmp_path)), "--verbose", "0", *extra]


def tiny_args(tmp_path: Path, **args: Any) -> TrainArgs:
    """:class:`TrainArgs` of a run under ``tmp_path/logs`` with the tiny config, quiet, no
    periodic checkpoints; ``args`` override or add to them."""
    if "conf_file" not in args:  # write_conf writes tmp_path/tiny.yml: not over a config given
        args["conf_file"] = str(write_conf(tmp_path))
    return TrainArgs(**{"log_folder": str(tmp_path / "logs"), "verbose": 0, "save_freq": 0, **args})


def start_curriculum(
    tmp_path: Path, curriculum: Path, n_timesteps: int, conf: Optional[Path] = None, **args: Any
) -> Trainer:
    """A new run of ``curriculum`` (not started yet) with :func:`tiny_args` (or the config
    ``conf``); ``args`` are more :class:`TrainArgs`."""
    if conf is not None:
        args["conf_file"] = str(conf)
    return start(tiny_args(tmp_path, curriculum=str(curriculum), n_timesteps=n_timesteps, **args))


def assert_curriculum_refused(tmp_path: Path, capsys: Any, path: Path, where: str, message: str) -> None:
    """The curriculum at ``path`` is a :class:`ConfigError` naming ``where`` and saying
    ``message``, and the CLI prints it as one line, exits 2 and writes no run folder."""
    with pytest.raises(ConfigError, match=where) as error:
        Curriculum.from_file(str(path))
    assert message in str(error.value)
    assert main(cli_args(tmp_path, "--curriculum", str(path))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "logs").exists()
