"""rl-zoo3 as a client: zoo/sac_blocks.py matches hyperparams/sac.yml and trains with our policy."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
from stable_baselines3 import SAC

from sb3_blocks.envs import make_env
from sb3_blocks.models import GraphSACPolicy
from sb3_blocks.training.config import load_file, resolve, select_entry
from sb3_blocks.training.trainer import HYPERPARAMS_DIR
from tests.tuning import ENV1

ROOT = Path(__file__).resolve().parents[2]
ZOO_CONF = ROOT / "zoo" / "sac_blocks.py"


def test_zoo_config_is_the_shipped_sac_default_in_rl_zoo3_form():
    zoo = load_file(str(ZOO_CONF))["default"]
    assert zoo["policy"] == "sb3_blocks.models.GraphSACPolicy"  # a dotted path rl-zoo3 imports
    assert zoo["monitor_kwargs"] == {"info_keywords": ("is_success",)}
    ours = resolve(select_entry(load_file(str(HYPERPARAMS_DIR / "sac.yml")), ENV1), SAC)
    theirs = resolve({k: v for k, v in zoo.items() if k != "monitor_kwargs"}, SAC)
    assert theirs == ours


def test_rl_zoo3_trains_our_env_with_our_policy_and_logs_is_success(tmp_path):
    pytest.importorskip("rl_zoo3")
    tiny = "policy_kwargs:dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=16, heads=2, n_rounds=1))"
    cmd = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        "sac",
        "--env",
        ENV1,
        "--gym-packages",
        "sb3_blocks",
        "-conf",
        str(ZOO_CONF),
        "-n",
        "120",
        "-f",
        str(tmp_path / "logs"),
        "--eval-freq",
        "-1",
        "--device",
        "cpu",
        "--seed",
        "0",
        "-params",
        "learning_starts:60",
        "batch_size:16",
        "buffer_size:2000",
        tiny,
    ]
    result = subprocess.run(
        cmd, cwd=tmp_path, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = (tmp_path / "logs" / "sac").iterdir()
    model = SAC.load(run / f"{ENV1}.zip", env=make_env(ENV1))
    assert isinstance(model.policy, GraphSACPolicy)
    assert model.policy.actor.features_extractor.features_dim == 16
    assert model.num_timesteps == 120
    lines = (run / "0.monitor.csv").read_text().splitlines()
    episodes = list(csv.DictReader(lines[1:]))
    assert len(episodes) == 2 and {e["is_success"] for e in episodes} <= {"0.0", "1.0"}
