"""The training loop: CLI output, curriculum advance, resume, SIGKILL, bad input."""

import csv
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3 import SAC
from stable_baselines3.common.save_util import load_from_pkl, load_from_zip_file

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models.algorithms import load_networks
from sb3_blocks.models.sac import GraphSAC
from sb3_blocks.train import main
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.trainer import TrainArgs, Trainer, start
from tests.envs.helpers import make
from tests.training.helpers import ENV1, ENV2, cli_args, start_curriculum, tiny_args, write_conf, write_curriculum

ROOT = Path(__file__).resolve().parents[2]


def only_run(tmp_path):
    runs = sorted((tmp_path / "logs" / "sac").iterdir())
    assert len(runs) == 1, runs
    return runs[0]


def test_cli_smoke_writes_a_reloadable_model_monitor_and_config(tmp_path):
    code = main(
        cli_args(
            tmp_path,
            "--env",
            ENV1,
            "-n",
            "300",
            "--eval-freq",
            "150",
            "--eval-episodes",
            "2",
            "-params",
            "gamma:0.9",
            "--env-kwargs",
            "p_start_in_gripper:0.5",
        )
    )
    assert code == 0
    run = only_run(tmp_path)
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["hyperparams"]["gamma"] == 0.9 and config["hyperparams"]["batch_size"] == 16
    assert config["n_timesteps"] == 300
    assert config["curriculum"]["stages"][0]["env_kwargs"] == {"p_start_in_gripper": 0.5}
    model = SAC.load(run / "model.zip", env=make(1, reward_type="Incremental"))
    assert model.num_timesteps == 300
    obs, _ = make(1, reward_type="Incremental").reset(seed=0)
    assert model.predict(obs, deterministic=True)[0].shape == (4,)
    monitor_file = next((run / "monitor").iterdir()) / "0.monitor.csv"
    lines = monitor_file.read_text().splitlines()
    assert lines[0].startswith("#")
    episodes = list(csv.DictReader(lines[1:]))
    assert len(episodes) == 6 and {e["l"] for e in episodes} == {"50"}
    assert {e["is_success"] for e in episodes} <= {"0.0", "1.0"}
    assert (run / "best_model.zip").is_file()
    history = yaml.safe_load((run / "stage_history.json").read_text())
    assert [e["step"] for e in history[0]["evaluations"]] == [150, 300]
    progress = (run / "logs" / "progress.csv").read_text().splitlines()[0]
    for column in ("eval/success_rate", "curriculum/stage", "train/ent_coef", "train/critic_loss"):
        assert column in progress
    assert any(p.name.startswith("events.out.tfevents") for p in (run / "logs").iterdir())
    assert ckpt.latest_checkpoint(run).name == "step_000000000300"


def test_help_documents_every_flag(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for flag in (
        "--algo",
        "--env",
        "--n-timesteps",
        "--log-folder",
        "--seed",
        "--device",
        "--conf-file",
        "--hyperparams",
        "--stage-params",
        "--env-kwargs",
        "--n-envs",
        "--eval-freq",
        "--eval-episodes",
        "--save-freq",
        "--tensorboard-log",
        "--progress",
        "--curriculum",
        "--resume",
        "--trained-agent",
        "--replay-buffer",
        "--start-stage",
        "--save-video",
        "--network",
        "--ema-horizon",
    ):
        assert flag in text, flag


def snapshot(model):
    return {
        "alpha": model.log_ent_coef.detach().clone(),
        "ent_opt": model.ent_coef_optimizer.state_dict(),
        "actor_opt": model.actor.optimizer.state_dict(),
        "critic_opt": model.critic.optimizer.state_dict(),
        "policy": {k: v.clone() for k, v in model.policy.state_dict().items()},
    }


def assert_same(a, b):
    torch.testing.assert_close(a["alpha"], b["alpha"], rtol=0, atol=0)
    for name in ("ent_opt", "actor_opt", "critic_opt"):
        assert a[name]["state"].keys() == b[name]["state"].keys()
        for key, state in a[name]["state"].items():
            for field, value in state.items():
                torch.testing.assert_close(value, b[name]["state"][key][field], rtol=0, atol=0)
    for key, value in a["policy"].items():
        torch.testing.assert_close(value, b["policy"][key], rtol=0, atol=0)


def test_two_stage_curriculum_advances_once_and_carries_the_state(tmp_path, monkeypatch):
    # The first stage's evaluation env counts anything within 1 m as placed: the threshold is met.
    stages = [
        {"name": "easy", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}},
        {"name": "two", "env": ENV2},
    ]
    curriculum = write_curriculum(
        tmp_path, stages, threshold=0.9, eval_episodes=2, eval_freq=150, env_kwargs={"max_blocks": 2}
    )
    trainer = start_curriculum(tmp_path, curriculum, 450)
    snapshots = {}
    original = Trainer._advance

    def advance(self):
        snapshots["before"] = snapshot(self.model)
        size = self.model.replay_buffer.size()
        result = original(self)
        snapshots["after"] = snapshot(self.model)
        snapshots["buffer"] = (size, self.model.replay_buffer.size())
        return result

    monkeypatch.setattr(Trainer, "_advance", advance)
    run = trainer.run()
    history = yaml.safe_load((run / "stage_history.json").read_text())
    assert [h["name"] for h in history] == ["easy", "two"]
    assert history[0]["completed_at_step"] == 150 and history[0]["success_rate"] == 1.0
    assert history[1]["started_at_step"] == 150 and history[1]["completed_at_step"] is None
    # The model that passed the first stage is kept as it was then, whatever is pruned later.
    assert sorted(p.name for p in (run / "stages").iterdir()) == ["stage0.zip"]
    passed = load_networks(GraphSAC, run / "stages" / "stage0.zip")
    assert passed.num_timesteps == 150
    for key, value in passed.policy.state_dict().items():
        torch.testing.assert_close(value, snapshots["before"]["policy"][key], rtol=0, atol=0)
    assert_same(snapshots["before"], snapshots["after"])
    # Padded stages share a space: the buffer carried over (SB3 stops learn() before storing
    # the transition of the step whose callback ended the stage, hence 149).
    assert snapshots["buffer"][0] == snapshots["buffer"][1] == 149
    assert trainer.model.num_timesteps == 450 and trainer.stage == 1
    assert trainer.model.env.get_attr("n_blocks")[0] == 2
    # The checkpoint written at the advance resumes in the second stage.
    states = [ckpt.read_state(p)["stage"] for p in ckpt.list_checkpoints(run)]
    assert states[-1] == 1


def test_resume_continues_num_timesteps_alpha_and_buffer(tmp_path):
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "300", "--eval-freq", "1000")) == 0
    run = only_run(tmp_path)
    saved = SAC.load(ckpt.latest_checkpoint(run) / "model.zip", env=make(1, reward_type="Incremental"))
    trainer_args = TrainArgs(resume=str(run), n_timesteps=None, verbose=0)
    from sb3_blocks.training.trainer import resume

    trainer = resume(trainer_args)
    assert trainer.model.num_timesteps == 300 and trainer.total_timesteps == 300  # the original budget
    torch.testing.assert_close(trainer.model.log_ent_coef, saved.log_ent_coef, rtol=0, atol=0)
    assert trainer.model.replay_buffer.size() == 300
    trainer.close()
    assert main(["--resume", str(run), "-n", "150", "--verbose", "0"]) == 0  # 150 more
    assert SAC.load(run / "model.zip", env=make(1, reward_type="Incremental")).num_timesteps == 450
    assert ckpt.latest_checkpoint(run).name == "step_000000000450"


def _logged_steps(run):
    with open(run / "logs" / "progress.csv", newline="") as file:
        return [int(float(row["time/total_timesteps"])) for row in csv.DictReader(file)]


def test_resume_keeps_progress_csv_up_to_the_checkpoint_and_appends(tmp_path):
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "300", "--eval-freq", "1000")) == 0
    run = only_run(tmp_path)
    assert _logged_steps(run) == [200]  # SB3 logs every 4 episodes of 50 steps
    # A row logged after the checkpoint (as by a run killed later) describes steps the
    # resumed run takes again: it is dropped; the earlier rows are kept.
    progress = run / "logs" / "progress.csv"
    first_row = progress.read_text().splitlines()[1].split(",")
    header = progress.read_text().splitlines()[0].split(",")
    first_row[header.index("time/total_timesteps")] = "350"
    progress.write_text(progress.read_text() + ",".join(first_row) + "\n")
    assert main(["--resume", str(run), "-n", "300", "--verbose", "0"]) == 0
    assert _logged_steps(run) == [200, 400, 600]
    assert not (run / "logs" / "progress.csv.bak").exists()
    with open(progress, newline="") as file:
        rows = list(csv.DictReader(file))
    assert rows[0]["train/n_updates"] and rows[-1]["train/critic_loss"]


def test_sigkill_mid_run_then_resume(tmp_path):
    conf = write_conf(tmp_path, n_timesteps=2000)
    cmd = [
        sys.executable,
        "-m",
        "sb3_blocks.train",
        "--env",
        ENV1,
        "-conf",
        str(conf),
        "-f",
        str(tmp_path / "logs"),
        "--save-freq",
        "200",
        "--eval-freq",
        "100000",
        "--verbose",
        "0",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    run = None
    while time.time() < deadline:
        runs = list((tmp_path / "logs" / "sac").glob("*_1"))
        if runs and ckpt.latest_checkpoint(runs[0]) is not None:
            run = runs[0]
            break
        assert process.poll() is None, process.stderr.read().decode()
        time.sleep(0.2)
    assert run is not None, "no checkpoint within the deadline"
    time.sleep(1.0)  # kill at some arbitrary point after the first checkpoint, maybe mid-write
    process.send_signal(signal.SIGKILL)
    process.wait()
    latest = ckpt.latest_checkpoint(run)
    step = ckpt.read_manifest(latest)["num_timesteps"]
    assert 200 <= step < 2000
    result = subprocess.run(
        [sys.executable, "-m", "sb3_blocks.train", "--resume", str(run)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    assert f"at step {step}" in result.stdout
    assert SAC.load(run / "model.zip", env=make(1, reward_type="Incremental")).num_timesteps == 2000


def digest(folder: Path):
    return {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "FetchBlockConstruction_3Blocks"], "unknown env id"),
        (["--env", "NoSuchEnv-v0"], "unknown env id 'NoSuchEnv-v0'"),
        (["--env", ENV1, "-conf", "missing.yml"], "hyperparameter file not found: missing.yml"),
        (["--env", ENV1, "-params", "lerning_rate:1e-3"], "did you mean 'learning_rate'"),
        (["--env", ENV1, "--algo", "ppo2"], "unknown algo 'ppo2'"),
        (["--curriculum", "missing.yml"], "curriculum file not found"),
        (["--resume", "no/such/run"], "resume folder not found"),
        (["--env", ENV1, "--curriculum", "x.yml"], "either --env or --curriculum"),
        (["--env", ENV1, "-i", "missing.zip"], "trained agent not found: missing.zip"),
        (["--env", ENV1, "--start-stage", "1"], "--start-stage 1 is out of range: the curriculum has 1 stage(s)"),
        (["--env", ENV1, "--network", "gcn"], "unknown network 'gcn'; valid: gatv2, deepset"),
        (["--env", ENV1, "--network", "deepset"], "network 'deepset' needs the graph policy"),
        (
            ["--env", ENV2.replace("_2Blocks_", "_3Blocks_"), "-params", "learning_starts:149"],
            "learning_starts 149 is shorter than the first episode (150 steps of FetchBlockConstruction_3Blocks",
        ),
        (
            ["--env", ENV1, "--n-envs", "3", "-params", "learning_starts:120"],
            "(50 steps of " + ENV1 + " x 3 env(s)): HER cannot sample before an episode ends; "
            "set -params learning_starts:150 or more",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    conf = write_conf(tmp_path)
    if "-conf" not in argv:
        argv = ["-conf", str(conf), *argv]
    assert main(["-f", str(tmp_path / "logs"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not (tmp_path / "logs").exists()  # nothing was created


def test_malformed_config_file(tmp_path, capsys):
    bad = tmp_path / "bad.yml"
    bad.write_text("default: {batch_size: [\n")
    assert main(["-conf", str(bad), "--env", ENV1, "-f", str(tmp_path / "logs")]) == 2
    assert "malformed YAML" in capsys.readouterr().err


def test_bad_resume_folders_leave_the_run_untouched(tmp_path, capsys):
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "200", "--eval-freq", "1000")) == 0
    run = only_run(tmp_path)
    before = digest(run)
    # Built for another env.
    assert main(["--resume", str(run), "--env", ENV2]) == 2
    assert f"was trained on {ENV1}, not {ENV2}" in capsys.readouterr().err
    # Corrupt checkpoint: no complete checkpoint left.
    latest = ckpt.latest_checkpoint(run)
    model_zip = latest / "model.zip"
    data = model_zip.read_bytes()
    model_zip.write_bytes(data[:-10])
    assert main(["--resume", str(run)]) == 2
    assert "no complete checkpoint" in capsys.readouterr().err
    model_zip.write_bytes(data)
    assert digest(run) == before
    # Not a run folder.
    assert main(["--resume", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err


GRAPH_TINY = "dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=16, heads=2, n_rounds=1))"


def run_graph_curriculum(tmp_path, monkeypatch, stages, **options):
    """Train the tiny graph policy through ``stages`` (400 steps, evaluations every 150);
    returns the trainer, its run folder and what the advance saw: model, snapshots and buffer
    before and after, and the learning_starts it left."""
    curriculum = write_curriculum(tmp_path, stages, threshold=0.9, eval_episodes=2, eval_freq=150, **options)
    conf = write_conf(tmp_path, policy="GraphPolicy", policy_kwargs=GRAPH_TINY)
    trainer = start_curriculum(tmp_path, curriculum, 400, conf, verbose=1)
    seen = {}
    original = Trainer._advance

    def advance(self):
        buffer = self.model.replay_buffer
        seen["before"], seen["model"] = snapshot(self.model), self.model
        seen["obs"] = {k: v[: buffer.size()].copy() for k, v in buffer.observations.items()}
        result = original(self)
        seen["after"], seen["buffer"] = snapshot(self.model), self.model.replay_buffer
        seen["size"], seen["learning_starts"] = self.model.replay_buffer.size(), self.model.learning_starts
        return result

    monkeypatch.setattr(Trainer, "_advance", advance)
    return trainer, trainer.run(), seen


def test_graph_policy_curriculum_across_block_counts_transfers_everything(tmp_path, monkeypatch):
    """Unpadded stages with 1 then 2 blocks: the observation space changes, so the trainer
    builds a model for 2 blocks and moves weights, target critics, optimizers and alpha."""
    stages = [
        {"name": "one", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}},
        {"name": "two", "env": ENV2},
    ]
    trainer, run, seen = run_graph_curriculum(tmp_path, monkeypatch, stages)
    assert seen["model"] is not trainer.model  # a new model for the new observation space
    assert_same(seen["before"], seen["after"])
    # an unpadded env cannot take the buffer: a fresh one, collected before learning resumes
    assert seen["size"] == 0 and seen["learning_starts"] == 150 + 120
    assert trainer.model.observation_space["observation"].shape == (40,)
    assert trainer.model.num_timesteps == 400
    resumed = SAC.load(ckpt.latest_checkpoint(run) / "model.zip", env=make(2, reward_type="Incremental"))
    obs, _ = make(2, reward_type="Incremental").reset(seed=1)
    np.testing.assert_allclose(
        resumed.predict(obs, deterministic=True)[0], trainer.model.predict(obs, deterministic=True)[0], atol=1e-6
    )


def test_a_fresh_buffer_waits_for_one_episode_of_the_new_stage(tmp_path, monkeypatch):
    """A stage whose episodes are longer than learning_starts (3 blocks: 150 steps, against
    120) delays learning by one of its episodes, not by learning_starts: HER samples only
    finished episodes, so learning_starts alone would fail at the first gradient step."""
    stages = [
        {"name": "one", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}},
        {"name": "three", "env": ENV2.replace("_2Blocks_", "_3Blocks_")},
    ]
    trainer, _, seen = run_graph_curriculum(tmp_path, monkeypatch, stages)
    assert seen["size"] == 0 and seen["learning_starts"] == 150 + 150
    assert trainer.model.num_timesteps == 400 and trainer.model.replay_buffer.size() == 250


def test_curriculum_into_more_padded_slots_widens_and_keeps_the_buffer(tmp_path, monkeypatch, capsys):
    """Stages padded to 2 slots, then a stage padded to 3: the new model gets every weight and
    the old buffer, re-padded to 3 slots (entries unchanged, new slots zero), and learns on
    at once instead of collecting a fresh buffer first."""
    stages = [
        {"name": "one", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}},
        {"name": "two", "env": ENV2, "env_kwargs": {"max_blocks": 3}, "eval_env_kwargs": {"max_blocks": 3}},
    ]
    trainer, _, seen = run_graph_curriculum(tmp_path, monkeypatch, stages, env_kwargs={"max_blocks": 2})
    assert seen["model"] is not trainer.model
    assert_same(seen["before"], seen["after"])
    buffer, old = seen["buffer"], seen["obs"]
    assert buffer is trainer.model.replay_buffer and seen["size"] == 149
    assert seen["learning_starts"] == 120  # not delayed: the data is there
    assert buffer.observations["observation"].shape[-1] == 55 and buffer.env is trainer.model.env
    np.testing.assert_array_equal(buffer.observations["observation"][:149, :, :40], old["observation"][:149])
    np.testing.assert_array_equal(buffer.observations["observation"][:149, :, 40:], 0.0)
    np.testing.assert_array_equal(buffer.observations["block_mask"][:149, :, :2], old["block_mask"][:149])
    np.testing.assert_array_equal(buffer.observations["desired_goal"][:149, :, 9:], old["desired_goal"][:149, :, 6:])
    assert trainer.model.replay_buffer.size() == 149 + (400 - 150)
    assert "replay buffer widened to 3 block slots" in capsys.readouterr().out


def test_network_flag_trains_that_core_in_actor_and_critics_and_resume_keeps_it(tmp_path, capsys):
    from sb3_blocks.models import DeepSetNetwork, DenseGraphNetwork

    conf = write_conf(tmp_path, policy="GraphPolicy", policy_kwargs=GRAPH_TINY, n_timesteps=200)
    argv = ["-f", str(tmp_path / "logs"), "-conf", str(conf), "--verbose", "0", "--env", ENV1, "--eval-freq", "1000"]
    with pytest.warns(UserWarning, match="network 'deepset' does not take heads=2"):
        assert main([*argv, "--network", "deepset"]) == 0
    run = only_run(tmp_path)
    config = yaml.safe_load((run / "config.yml").read_text())
    # The config's other extractor settings are kept beside the network, GATv2's heads dropped.
    assert config["hyperparams"]["policy_kwargs"]["features_extractor_kwargs"] == {
        "embed_dim": 16,
        "n_rounds": 1,
        "network": "deepset",
    }
    model = SAC.load(run / "model.zip", env=make(1, reward_type="Incremental"))
    assert model.actor.features_extractor.network == "deepset"
    for net in (model.actor, model.critic, model.critic_target):
        assert any(isinstance(m, DeepSetNetwork) for m in net.modules())
        assert not any(isinstance(m, DenseGraphNetwork) for m in net.modules())  # no GATv2 left
    before = digest(run)
    assert main(["--resume", str(run), "--network", "mhsa", "-n", "100"]) == 2
    assert "was trained with network deepset, not mhsa (a resumed run keeps its network)" in capsys.readouterr().err
    assert digest(run) == before
    assert main(["--resume", str(run), "--network", "deepset", "-n", "100", "--verbose", "0"]) == 0
    assert SAC.load(run / "model.zip", env=make(1, reward_type="Incremental")).num_timesteps == 300


def test_trained_agent_starts_a_later_stage_with_its_networks_optimizers_and_alpha(tmp_path):
    """-i MODEL --start-stage 1: a 1-block graph agent goes on with the 2-block stage of a
    curriculum in a new run that counts its own steps; stage 0 is recorded as skipped."""
    conf = write_conf(tmp_path, policy="GraphPolicy", policy_kwargs=GRAPH_TINY)
    first = ["-f", str(tmp_path / "first"), "-conf", str(conf), "--verbose", "0", "--env", ENV1, "-n", "250"]
    assert main([*first, "--eval-freq", "1000"]) == 0
    agent = next((tmp_path / "first" / "sac").iterdir()) / "model.zip"
    source = SAC.load(agent, env=make(1, reward_type="Incremental"))
    stages = [{"name": "one", "env": ENV1}, {"name": "two", "env": ENV2}]
    curriculum = write_curriculum(tmp_path, stages, threshold=0.9, eval_episodes=2, eval_freq=1000)
    # The agent as SB3's load takes it, with or without .zip.
    trainer = start_curriculum(tmp_path, curriculum, 200, conf, trained_agent=str(agent.with_suffix("")), start_stage=1)
    model = trainer.model
    assert trainer.stage == 1 and model.observation_space["observation"].shape == (40,)
    assert model.num_timesteps == 0 and model.replay_buffer.size() == 0
    assert_same(snapshot(source), snapshot(model))
    run = trainer.run()
    assert trainer.model.num_timesteps == 200
    history = yaml.safe_load((run / "stage_history.json").read_text())
    assert history[0]["skipped"] is True and history[0]["started_at_step"] is None
    assert history[1]["name"] == "two" and history[1]["started_at_step"] == 0
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["trained_agent"] == str(agent) and config["start_stage"] == 1
    assert ckpt.read_state(ckpt.latest_checkpoint(run))["stage"] == 1


def test_trained_agent_that_does_not_fit_is_one_line_and_leaves_nothing(tmp_path, capsys):
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "200", "--eval-freq", "1000")) == 0
    agent = only_run(tmp_path) / "model.zip"  # an MLP policy for 1 block
    before = digest(tmp_path / "logs")
    conf = write_conf(tmp_path, policy="GraphPolicy", policy_kwargs=GRAPH_TINY)
    argv = ["-f", str(tmp_path / "logs"), "-conf", str(conf), "--env", ENV1, "-i", str(agent)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: trained agent {agent} does not fit this run's policy"), err
    assert digest(tmp_path / "logs") == before  # no half-made run folder


ENV_1TO2 = ENV2.replace("_2Blocks_", "_1to2Blocks_")


def run_1to2_blocks(tmp_path):
    """A 300-step run of 1 or 2 blocks padded to 2 slots: its folder and its saved buffer."""
    assert main(cli_args(tmp_path, "--env", ENV_1TO2, "-n", "300", "--eval-freq", "1000")) == 0
    first = only_run(tmp_path)
    return first, load_from_pkl(ckpt.latest_checkpoint(first) / "replay_buffer.pkl")


def start_with_buffer(tmp_path, first, env, max_blocks, conf=None, **kwargs):
    """A new run on ``env`` padded to ``max_blocks``, started with ``first``'s buffer."""
    args = TrainArgs(
        env=env,
        env_kwargs={"max_blocks": max_blocks},
        conf_file=str(conf or write_conf(tmp_path)),
        log_folder=str(tmp_path / "second"),
        replay_buffer=str(first),
        save_freq=0,
        **{"verbose": 0, **kwargs},
    )
    return start(args)


def test_replay_buffer_starts_a_new_run_with_that_buffer_under_its_own_reward(tmp_path, capsys):
    """-i MODEL --replay-buffer RUN: a 1-or-2-block run's buffer (padded to 2 slots) goes on
    into a 2-block run padded the same way, its episodes intact and its HER rewards now
    computed by the new run's env."""
    first, saved = run_1to2_blocks(tmp_path)
    trainer = start_with_buffer(
        tmp_path, first, ENV2, 2, n_timesteps=100, trained_agent=str(first / "model.zip"), verbose=1
    )
    buffer = trainer.model.replay_buffer
    assert buffer.size() == saved.size() == 300 and buffer.env is trainer.model.env
    for key in ("observation", "block_mask", "desired_goal"):
        np.testing.assert_array_equal(buffer.observations[key][:300], saved.observations[key][:300])
    run = trainer.run()
    assert "replay buffer holds 300 transitions" in capsys.readouterr().out
    assert trainer.model.num_timesteps == 100 and trainer.model.replay_buffer.size() == 400
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["replay_buffer"] == str(ckpt.latest_checkpoint(first) / "replay_buffer.pkl")


def test_replay_buffer_into_a_run_of_another_reward_trains_on_that_reward(tmp_path, capsys):
    """--replay-buffer of an Incremental run into a Block1Only run: the stored rewards (what
    SB3 samples with the real goal) are recomputed, and the run says how many changed."""
    first, saved = run_1to2_blocks(tmp_path)
    env = ENV2.replace("IncrementalReward", "Block1OnlyReward")
    trainer = start_with_buffer(tmp_path, first, env, 2, n_timesteps=100, verbose=1)
    buffer = trainer.model.replay_buffer
    achieved, desired = buffer.next_observations["achieved_goal"][:300, 0], buffer.observations["desired_goal"][:300, 0]
    expected = trainer.model.env.env_method("compute_reward", achieved, desired, [{}] * 300, indices=[0])[0]
    np.testing.assert_array_equal(buffer.rewards[:300, 0], expected)
    changed = int(np.count_nonzero(saved.rewards[:300, 0] != expected))
    assert changed > 0, "the test needs stored rewards that the new reward changes"
    out = capsys.readouterr().out
    assert f"replay buffer: {changed} of 300 stored rewards recomputed under this env's reward" in out, out
    trainer.close()


def test_replay_buffer_of_fewer_slots_is_widened_to_a_run_padded_to_more(tmp_path, capsys):
    """--replay-buffer of a run padded to 2 slots into a 3-block run padded to 3: the buffer
    is re-padded (a 2-block stage's data into a 3-block stage)."""
    first, saved = run_1to2_blocks(tmp_path)
    conf = write_conf(tmp_path, policy="GraphPolicy", policy_kwargs=GRAPH_TINY)
    trainer = start_with_buffer(tmp_path, first, ENV2.replace("_2Blocks_", "_3Blocks_"), 3, n_timesteps=60, conf=conf)
    buffer = trainer.model.replay_buffer
    assert buffer.size() == 300 and buffer.observation_space == trainer.model.observation_space
    np.testing.assert_array_equal(
        buffer.observations["observation"][:300, :, :40], saved.observations["observation"][:300]
    )
    np.testing.assert_array_equal(buffer.next_observations["block_mask"][:300, :, 2], 0.0)
    trainer.run()
    assert trainer.model.replay_buffer.size() == 360


def test_replay_buffer_that_does_not_fit_is_one_line_and_leaves_nothing(tmp_path, capsys):
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "200", "--eval-freq", "1000")) == 0
    first = only_run(tmp_path)
    before = digest(tmp_path / "logs")
    cases = [
        (["--env", ENV2, "--replay-buffer", str(first)], "does not fit this run's env: its observation_space"),
        (["--env", ENV1, "--replay-buffer", str(tmp_path / "none.pkl")], "replay buffer not found"),
        (["--resume", str(first), "--replay-buffer", str(first)], "--replay-buffer starts a new run"),
    ]
    for argv, message in cases:
        assert main(cli_args(tmp_path, *argv)) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert digest(tmp_path / "logs") == before


def test_parallel_envs_and_video(tmp_path):
    """--n-envs 2 trains on a SubprocVecEnv (one monitor file per env); --save-video writes
    an mp4 of the deterministic policy into the run's videos/."""
    args = cli_args(tmp_path, "--env", ENV1, "-n", "400", "--n-envs", "2", "--eval-freq", "1000", "--save-video")
    assert main(args) == 0
    run = only_run(tmp_path)
    monitors = sorted(p.name for p in next((run / "monitor").iterdir()).iterdir())
    assert monitors == ["0.monitor.csv", "1.monitor.csv"]
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["n_envs"] == 2
    videos = list((run / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
    from stable_baselines3.common.vec_env import SubprocVecEnv

    trainer = start(
        TrainArgs(
            env=ENV1, n_envs=2, conf_file=str(write_conf(tmp_path)), log_folder=str(tmp_path / "logs2"), verbose=0
        )
    )
    try:
        assert isinstance(trainer.env, SubprocVecEnv) and trainer.env.num_envs == 2
    finally:
        trainer.close()


def test_evaluations_npz_continues_across_resume_and_matches_the_stage_history(tmp_path):
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "300", "--eval-freq", "100", "--eval-episodes", "2")) == 0
    run = only_run(tmp_path)
    assert main(["--resume", str(run), "-n", "200", "--verbose", "0"]) == 0
    with np.load(run / "evaluations.npz") as data:
        timesteps, results, successes = data["timesteps"], data["results"], data["successes"]
        lengths = data["ep_lengths"]
    assert timesteps.tolist() == [100, 200, 300, 400, 500]  # nothing repeated, nothing lost on resume
    assert results.shape == lengths.shape == successes.shape == (5, 2)
    history = yaml.safe_load((run / "stage_history.json").read_text())[0]["evaluations"]
    assert [e["step"] for e in history] == timesteps.tolist()
    np.testing.assert_allclose([e["mean_reward"] for e in history], results.mean(axis=1))
    np.testing.assert_allclose([e["success_rate"] for e in history], successes.mean(axis=1))
    assert all(e["mean_ep_length"] == 50.0 for e in history)
    # Another number of episodes per evaluation: the file is kept under another name, a new one begins.
    with pytest.warns(UserWarning, match="has 2 episodes per evaluation, this run 3"):
        assert main(["--resume", str(run), "-n", "100", "--eval-episodes", "3", "--verbose", "0"]) == 0
    with np.load(run / "evaluations_until_step_500.npz") as old, np.load(run / "evaluations.npz") as new:
        assert old["timesteps"].tolist() == timesteps.tolist()
        assert new["timesteps"].tolist() == [600] and new["results"].shape == (1, 3)


def test_a_callback_after_eval_sees_each_evaluation_and_can_end_the_run(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_blocks.training.curriculum import CurriculumCallback

    class StopAtSecond(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen = []

        def _on_step(self):
            assert isinstance(self.parent, CurriculumCallback)
            self.seen.append((self.num_timesteps, self.parent.last_success_rate))
            return len(self.seen) < 2

    trainer = start(tiny_args(tmp_path, env=ENV1, n_timesteps=600, eval_freq=100, eval_episodes=2))
    stop = StopAtSecond()
    trainer.callback_after_eval = stop
    run = trainer.run()
    assert [step for step, _ in stop.seen] == [100, 200] and trainer.stopped_by_callback
    assert trainer.model.num_timesteps == 200
    history = yaml.safe_load((run / "stage_history.json").read_text())[0]["evaluations"]
    assert [(e["step"], e["success_rate"]) for e in history] == stop.seen  # recorded before the callback ran


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_or_sigterm_saves_a_checkpoint_and_model_at_the_step_reached_then_resume(tmp_path, signum, code):
    conf = write_conf(tmp_path, n_timesteps=5000)
    cmd = [sys.executable, "-m", "sb3_blocks.train", "--env", ENV1, "-conf", str(conf), "-f", str(tmp_path / "logs")]
    cmd += ["--save-freq", "200", "--eval-freq", "100000", "--verbose", "1", "--progress-interval", "1000"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # As a terminal's Ctrl-C would find it, even when pytest runs where SIGINT is ignored (a
    # background job of a non-interactive shell): a child inherits the ignored disposition.
    process = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 240
    run = None
    while time.time() < deadline and run is None:
        runs = list((tmp_path / "logs" / "sac").glob("*_1"))
        if runs and ckpt.latest_checkpoint(runs[0]) is not None:
            run = runs[0]
        assert process.poll() is None, process.stderr.read()
        time.sleep(0.2)
    assert run is not None, "no checkpoint within the deadline"
    time.sleep(1.0)
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == code, stderr
    assert "Traceback" not in stderr, stderr
    latest = ckpt.latest_checkpoint(run)
    step = ckpt.read_manifest(latest)["num_timesteps"]
    assert 200 <= step < 5000, step
    assert f"interrupted at step {step} ({signal.Signals(signum).name})" in stdout
    model = SAC.load(run / "model.zip", env=make(1, reward_type="Incremental"))
    assert model.num_timesteps == step  # model.zip and the checkpoint are the same step
    assert main(["--resume", str(run), "-n", "100", "--verbose", "0"]) == 0
    assert SAC.load(run / "model.zip", env=make(1, reward_type="Incremental")).num_timesteps == step + 100


RELEASED = ["--env-kwargs", "held_penalty:0.5", "gripper_away:False"]


def test_a_reward_that_reads_infos_gets_a_buffer_that_stores_them_and_keeps_it_on_resume(tmp_path, capsys):
    """held_penalty computes rewards from info["held"]: the run's HER buffer stores every
    transition's info (SB3's copy_info_dict, off by default), trains on it, and a resumed run
    goes on with the same buffer."""
    assert main(cli_args(tmp_path, "--env", ENV2, "-n", "300", "--eval-freq", "1000", "--verbose", "1", *RELEASED)) == 0
    assert "replay buffer stores every transition's info (copy_info_dict): stage 0 computes rewards" in (
        capsys.readouterr().out
    )
    run = only_run(tmp_path)
    data, _, _ = load_from_zip_file(run / "model.zip")
    assert data["replay_buffer_kwargs"]["copy_info_dict"] is True
    buffer = load_from_pkl(ckpt.latest_checkpoint(run) / "replay_buffer.pkl")
    assert buffer.copy_info_dict and buffer.size() == 300
    infos = buffer.infos[:300, 0]
    assert all(info["held"].shape == (2,) for info in infos)
    env = FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", held_penalty=0.5, gripper_away=False)
    stored = env.compute_reward(
        buffer.next_observations["achieved_goal"][:300, 0], buffer.observations["desired_goal"][:300, 0], infos
    )
    np.testing.assert_array_equal(buffer.rewards[:300, 0], stored)  # the step's reward is the relabelling one
    assert main(["--resume", str(run), "-n", "100", "--verbose", "0"]) == 0  # 100 more steps
    resumed = load_from_pkl(ckpt.latest_checkpoint(run) / "replay_buffer.pkl")
    assert resumed.copy_info_dict and resumed.size() == 400
    assert all("held" in info for info in resumed.infos[:400, 0])


def test_a_reward_that_reads_infos_refuses_a_buffer_that_drops_them(tmp_path, capsys):
    """copy_info_dict false for a held_penalty stage, or a stored buffer without infos into
    such a run: one line naming the fix, and no run folder."""
    conf = write_conf(
        tmp_path, replay_buffer_kwargs="dict(n_sampled_goal=2, goal_selection_strategy='future', copy_info_dict=False)"
    )
    args = ["-f", str(tmp_path / "logs"), "-conf", str(conf), "--verbose", "0", "--env", ENV2, *RELEASED]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "stage 0 computes rewards from each transition's info (held_penalty or release_bonus)" in err
    assert "copy_info_dict: false; remove it or set it true" in err
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").rglob("config.yml"))
    assert main(cli_args(tmp_path, "--env", ENV2, "-n", "200", "--eval-freq", "1000")) == 0
    first = only_run(tmp_path)
    second = tmp_path / "second"
    assert (
        main(
            [
                "-f",
                str(second),
                "-conf",
                str(write_conf(tmp_path)),
                "--verbose",
                "0",
                "--env",
                ENV2,
                *RELEASED,
                "--replay-buffer",
                str(first),
            ]
        )
        == 2
    )
    assert "stores no infos (copy_info_dict False), but this run reads them (a held_penalty" in capsys.readouterr().err
    assert not second.exists() or not any(second.rglob("config.yml"))
