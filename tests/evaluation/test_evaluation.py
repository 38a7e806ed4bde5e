"""Evaluation suite, failure modes, curves and attention maps."""

import json

import imageio.v2 as imageio
import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.evaluate import main as evaluate_main
from sb3_blocks.evaluation import (
    GENERALISATION,
    TABLE1,
    EvaluationError,
    failure_mode,
    load_model,
    policy_for,
    run_episodes,
)
from sb3_blocks.evaluation.media import attention_maps, plot_attention, plot_generalisation, plot_runs, series_style
from sb3_blocks.evaluation.suite import curve_table
from sb3_blocks.models import GraphSACPolicy
from sb3_blocks.plot import main as plot_main
from sb3_blocks.train import main as train_main
from tests.envs.helpers import make
from tests.training.helpers import ENV1, cli_args

TINY_GRAPH = dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=8, heads=2, n_rounds=2))


@pytest.fixture(scope="module")
def graph_model_path(tmp_path_factory):
    """An untrained graph SAC + HER model for 2 blocks, saved."""
    env = make(2, reward_type="Incremental")
    model = SAC(
        GraphSACPolicy,
        env,
        replay_buffer_class=HerReplayBuffer,
        learning_starts=0,
        buffer_size=200,
        policy_kwargs=TINY_GRAPH,
        seed=0,
        device="cpu",
    )
    path = tmp_path_factory.mktemp("model") / "graph.zip"
    model.save(path)
    return path


def test_table1_suite_writes_table_csv_json_and_videos(graph_model_path, tmp_path, capsys):
    out = tmp_path / "eval"
    assert (
        evaluate_main(
            [
                "--model",
                str(graph_model_path),
                "--suite",
                "table1",
                "--episodes",
                "1",
                "--seeds",
                "0",
                "--save-video",
                "--video-size",
                "48",
                "--max-steps",
                "20",
                "--output",
                str(out),
            ]
        )
        == 0
    )
    table = (out / "results.md").read_text()
    for label, _, _, _ in TABLE1:
        assert label in table
    assert "| Azize 2021 | 1.00 | 0.00 | 0.91 (+- 0.03)" in table
    rows = json.loads((out / "results.json").read_text())["results"]
    assert [r["episodes"] for r in rows] == [1] * len(TABLE1)
    assert {r["mean_length"] for r in rows} == {20}
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert len(csv_lines) == len(TABLE1) + 1 and "success_rate" in csv_lines[0]
    video = out / "3Blocks_Stack_True.mp4"
    frames = imageio.mimread(video, memtest=False)
    assert len(frames) == 21 and frames[0].shape == (48, 48, 3) and frames[0].std() > 10
    assert "success" in capsys.readouterr().out


def test_generalisation_suite_writes_the_curve_table_and_png(graph_model_path, tmp_path):
    out = tmp_path / "eval"
    # A 10 m threshold: every block counts as placed, so every cell is exactly 1.00.
    args = ["--model", str(graph_model_path), "--suite", "generalisation", "--episodes", "1", "--seeds", "0", "1"]
    args += ["--max-steps", "2", "--env-kwargs", "distance_threshold:10.0", "--output", str(out)]
    assert evaluate_main(args) == 0
    rows = json.loads((out / "results.json").read_text())["results"]
    envs = [r["env"] for r in rows]
    assert envs == [env_id for _, env_id, _, _ in GENERALISATION] and len(envs) == 12
    assert [(e.split("_")[1], "TrueStackonly" in e) for e in envs] == [
        (f"{n}Blocks", stack) for stack in (False, True) for n in range(1, 7)
    ]
    table = (out / "results.md").read_text()
    assert "| stack | N = 1 | N = 2 | N = 3 | N = 4 | N = 5 | N = 6 |" in table
    assert "| False | " + " | ".join(["1.00 (+- 0.00)"] * 6) + " |" in table
    assert "| True | " + " | ".join(["1.00 (+- 0.00)"] * 6) + " |" in table
    assert "Azize 2021" not in table  # no published figures for this suite, so no empty row for them
    image = imageio.imread(out / "generalisation.png")
    assert image.shape[0] > 200 and image.std() > 10
    # Two models' folders in one figure, one labelled and one named by its folder.
    assert plot_main(["--generalisation", f"mine={out}", str(out), "-o", str(tmp_path / "both.png")]) == 0
    assert imageio.imread(tmp_path / "both.png").std() > 10


def test_curve_table_groups_single_towers_by_stack_and_n():
    def row(n, stack, case, rate):
        env = f"FetchBlockConstruction_{n}Blocks_IncrementalReward_DictstateObs_42Rendersize_{stack}Stackonly_"
        env += f"{case}Case-v1"
        return {"env": env, "success_rate": rate, "success_std": 0.05}

    rows = [row(2, True, "Singletower", 0.5), row(1, False, "Singletower", 0.9), row(3, False, "Pyramid", 0.7)]
    assert curve_table(rows) == (
        "| stack | N = 1 | N = 2 |\n|---|---|---|\n| False | 0.90 (+- 0.05) | n/a |\n| True | n/a | 0.50 (+- 0.05) |\n"
    )


def test_plot_generalisation_draws_several_models(tmp_path):
    rows = [
        {"env": env_id, "success_rate": 1.0 / (i + 1), "success_std": 0.1}
        for i, (_, env_id, _, _) in enumerate(GENERALISATION)
    ]
    path = plot_generalisation({"a": rows, "b": rows[:3]}, str(tmp_path / "g.png"), title="t")
    assert imageio.imread(path).std() > 10


def test_series_styles_differ_for_forty_lines():
    styles = [tuple(sorted(series_style(i).items())) for i in range(40)]
    assert len(set(styles)) == 40, "two of the first 40 lines of a plot share colour, line style and marker"
    assert series_style(0) == {"color": "C0", "linestyle": "-", "marker": "o"}
    assert series_style(10) == {"color": "C0", "linestyle": "--", "marker": "s"}
    with pytest.raises(ValueError, match="0 or more"):
        series_style(-1)


def test_env_kwargs_reach_every_evaluation_env(graph_model_path, tmp_path, capsys):
    out = tmp_path / "eval"
    env_id = make(2, reward_type="Incremental").spec.id
    common = ["--model", str(graph_model_path), "--env", env_id, "--episodes", "2", "--seeds", "0", "--max-steps", "3"]
    # A 10 m threshold: every block is "placed", so even an untrained model succeeds.
    assert evaluate_main([*common, "--env-kwargs", "distance_threshold:10.0", "--output", str(out)]) == 0
    row = json.loads((out / "results.json").read_text())["results"][0]
    assert row["success_rate"] == 1.0 and row["env_kwargs"] == {"distance_threshold": 10.0}
    assert evaluate_main([*common, "--output", str(tmp_path / "plain")]) == 0
    assert json.loads((tmp_path / "plain" / "results.json").read_text())["results"][0]["success_rate"] == 0.0
    capsys.readouterr()
    assert evaluate_main([*common, "--env-kwargs", "bogus:1", "--output", str(tmp_path / "bad")]) == 2
    assert "bogus" in capsys.readouterr().err


def test_two_block_model_runs_on_four_blocks(graph_model_path):
    model = load_model(str(graph_model_path))
    env = FetchBlockConstructionEnv(n_blocks=4, reward_type="Incremental", stack_only=True)
    policy = policy_for(model, env.observation_space)
    assert policy.observation_space["observation"].shape == (70,)
    episodes = run_episodes(policy, env, n_episodes=1, seed=0)  # unwrapped: ends at 50 N
    assert episodes[0].length == 200
    # The same weights: on the 2-block space the rebuilt policy equals the saved one.
    two = FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental")
    obs, _ = two.reset(seed=3)
    rebuilt = policy_for(model, make(2, reward_type="Incremental", max_blocks=3).observation_space)
    padded_obs = make(2, reward_type="Incremental", max_blocks=3).reset(seed=3)[0]
    np.testing.assert_allclose(
        rebuilt.predict(padded_obs, deterministic=True)[0], model.policy.predict(obs, deterministic=True)[0], atol=1e-5
    )


def test_mlp_model_on_another_block_count_is_a_clear_error(tmp_path):
    model = SAC("MultiInputPolicy", make(1), policy_kwargs=dict(net_arch=[8]), device="cpu")
    model.save(tmp_path / "mlp.zip")
    loaded = load_model(str(tmp_path / "mlp.zip"))
    with pytest.raises(EvaluationError, match="cannot run on a different number of blocks"):
        policy_for(loaded, make(3).observation_space)
    with pytest.raises(EvaluationError, match="model not found"):
        load_model(str(tmp_path / "nope.zip"))


def test_failure_modes_from_constructed_states():
    assert failure_mode(np.array([0.425, 0.475]), ever_complete=False, success=True) is None
    assert failure_mode(np.array([0.425, 0.39]), ever_complete=True, success=False) == "fallen"
    assert failure_mode(np.array([0.425, 0.425]), ever_complete=True, success=False) == "toppled"
    assert failure_mode(np.array([0.425, 0.425]), ever_complete=False, success=False) == "timeout"


class StillPolicy:
    """Does nothing: zero actions."""

    def predict(self, obs, deterministic=True):
        return np.zeros(4, dtype=np.float32), None


class KnockOff(FetchBlockConstructionEnv):
    """Starts block 1 beside the table, below its surface: it falls to the floor."""

    def _place_blocks(self):
        super()._place_blocks()
        self.set_block_poses(np.array([[1.7, 0.75, 0.3]]), [1])


def test_a_block_below_the_table_counts_as_fallen():
    env = KnockOff(n_blocks=2)
    from gymnasium.wrappers import TimeLimit

    episodes = run_episodes(StillPolicy(), TimeLimit(env, 20), n_episodes=1, seed=0)
    assert episodes[0].failure == "fallen" and not episodes[0].success


def test_plot_and_attention_pngs_are_written_and_not_blank(tmp_path, graph_model_path):
    for seed in (0, 1):
        assert (
            train_main(
                cli_args(
                    tmp_path,
                    "--env",
                    ENV1,
                    "-n",
                    "300",
                    "--eval-freq",
                    "150",
                    "--eval-episodes",
                    "1",
                    "--seed",
                    str(seed),
                )
            )
            == 0
        )
    runs = sorted(str(p) for p in (tmp_path / "logs" / "sac").iterdir())
    out = tmp_path / "curves.png"
    assert plot_main([*runs, "-o", str(out), "--window", "2"]) == 0
    image = imageio.imread(out)
    assert image.shape[0] > 300 and image[..., :3].std() > 20
    assert plot_runs(runs[:1], str(tmp_path / "one.png")) == str(tmp_path / "one.png")

    model = load_model(str(graph_model_path))
    env = make(3, reward_type="Incremental", stack_only=True)
    maps = attention_maps(policy_for(model, env.observation_space), env, seed=0, max_steps=5)
    assert maps.shape == (5, 2, 2, 3, 3)  # steps, rounds, heads, N, N
    np.testing.assert_allclose(maps.sum(axis=-1), 1.0, atol=1e-5)
    png = plot_attention(maps, str(tmp_path / "attention.png"), title="test")
    assert imageio.imread(png)[..., :3].std() > 20


def test_plot_rejects_a_folder_that_is_not_a_run(tmp_path, capsys):
    assert plot_main([str(tmp_path)]) == 2
    assert "not a sb3_blocks run folder" in capsys.readouterr().err
    assert plot_main(["--generalisation", str(tmp_path)]) == 2
    assert "has no results.json" in capsys.readouterr().err
