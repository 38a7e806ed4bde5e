"""Tests of the sweeps (python -m sb3_blocks.tune) and of the rl-zoo3 config; shared tiny settings."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List

import yaml

ENV1 = "FetchBlockConstruction_1Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1"

#: A graph SAC small enough for a trial of a few seconds on one core (episodes: 50 steps).
TINY_GRAPH: Dict[str, Any] = {
    "n_timesteps": 150,
    "policy": "GraphPolicy",
    "learning_starts": 60,
    "batch_size": 16,
    "buffer_size": 2000,
    "replay_buffer_class": "HerReplayBuffer",
    "replay_buffer_kwargs": "dict(n_sampled_goal=2, goal_selection_strategy='future')",
    # negative_slope and backend are not sampled: they must survive the merge
    "policy_kwargs": "dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=16, heads=2, n_rounds=1, "
    "negative_slope=0.1, backend='dense'))",
}

#: The default space narrowed to tiny networks and batches (every parameter still sampled).
TINY_SPACE: Dict[str, Any] = {
    "batch_size": [16],
    "train_freq": [1, 2],
    "embed_dim": [16],
    "heads": [1, 2],
    "n_rounds": [1],
    "n_sampled_goal": [1, 2],
}


def write_files(folder: Path, **overrides: Any) -> Dict[str, Path]:
    """``tiny.yml`` (TINY_GRAPH with overrides) and ``space.yml`` (TINY_SPACE) in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    conf = folder / "tiny.yml"
    conf.write_text(yaml.safe_dump({"default": {**TINY_GRAPH, **overrides}}))
    space = folder / "space.yml"
    space.write_text(yaml.safe_dump(TINY_SPACE))
    return {"conf": conf, "space": space}


def tune_argv(folder: Path, *extra: str, n_timesteps: int = 150, n_evaluations: int = 2) -> List[str]:
    """Flags of a tiny sweep on ENV1 with its study under ``folder/logs``."""
    files = write_files(folder)
    return [
        "--env",
        ENV1,
        "-conf",
        str(files["conf"]),
        "--space",
        str(files["space"]),
        "-f",
        str(folder / "logs"),
        "-n",
        str(n_timesteps),
        "--n-evaluations",
        str(n_evaluations),
        "--eval-episodes",
        "1",
        "--device",
        "cpu",
        *extra,
    ]


def study_folder(folder: Path) -> Path:
    """The one study folder under ``folder/logs``."""
    (study,) = [p for p in (folder / "logs").iterdir() if p.is_dir()]
    return study
