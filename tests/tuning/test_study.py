"""Sweeps end to end: the CLI, exports, resume, pruning and divergence, several workers on one
journal file, and on PostgreSQL where a server can be started here."""

import csv
import dataclasses
import glob
import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from stable_baselines3 import SAC

optuna = pytest.importorskip("optuna")

from sb3_blocks.envs import make_env  # noqa: E402
from sb3_blocks.models import DeepSetNetwork, GraphFeaturesExtractor, GraphSAC, GraphSACPolicy  # noqa: E402
from sb3_blocks.train import main as train_main  # noqa: E402
from sb3_blocks.training.config import evaluate_string, resolve  # noqa: E402
from sb3_blocks.training.trainer import start  # noqa: E402
from sb3_blocks.tune import main  # noqa: E402
from sb3_blocks.tuning.config import Base, TuneArgs, make_pruner, study_attributes  # noqa: E402
from sb3_blocks.tuning.export import best_entry, to_expression, write_trials_csv  # noqa: E402
from sb3_blocks.tuning.objective import Objective, divergence_error, divergence_reason  # noqa: E402
from sb3_blocks.tuning.storage import HEARTBEAT_ENV, open_storage  # noqa: E402
from sb3_blocks.tuning.workers import count_trials, split_trials, wait_for_running_trials  # noqa: E402
from tests.tuning import ENV1, study_folder, tune_argv, write_files  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def load(folder, storage=None):
    study_dir = study_folder(folder)
    storage = storage or optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(study_dir / "study.journal"))
    )
    return optuna.load_study(study_name=study_dir.name, storage=storage)


def tiny_args(folder, args=None, **conf):
    """TuneArgs of a tiny sweep on ENV1 (``write_files`` with ``conf``), study under ``folder/logs``."""
    files = write_files(folder, **conf)
    return TuneArgs(
        env=ENV1,
        conf_file=str(files["conf"]),
        space=str(files["space"]),
        log_folder=str(folder / "logs"),
        **(args or {}),
    )


def read_csv(path):
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


# ------------------------------------------------------------------ the CLI
def test_two_trial_sweep_writes_study_csv_and_a_best_entry_that_train_accepts(tmp_path, capsys):
    assert main(tune_argv(tmp_path, "--n-trials", "2", "--seed", "3")) == 0
    out = capsys.readouterr()
    folder = study_folder(tmp_path)
    assert folder.name == f"sac_{ENV1}"
    study = load(tmp_path)
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE"]
    for trial in study.trials:
        assert sorted(trial.intermediate_values) == [1, 2]  # one report per evaluation
        run_dir = Path(trial.user_attrs["run_dir"])
        assert (run_dir / "model.zip").is_file() and not (run_dir / "checkpoints").exists()
        assert run_dir.parent.parent.name == f"trial_{trial.number:04d}"
    assert "trial 0 complete" in out.out and "trial 1 complete" in out.out
    assert "trials:" in out.err and "2/2" in out.err  # the progress bar

    rows = read_csv(folder / "trials.csv")
    assert [r["number"] for r in rows] == ["0", "1"] and {r["state"] for r in rows} == {"COMPLETE"}
    assert rows[0]["params_embed_dim"] == "16" and rows[0]["params_pooling"] in ("attention", "mean", "max", "sum")

    best_file = folder / "best_hyperparams.yml"
    data = yaml.safe_load(best_file.read_text())
    assert list(data) == [ENV1]
    entry = data[ENV1]
    best = study.best_trial
    assert entry["learning_rate"] == pytest.approx(best.params["learning_rate"])
    assert entry["n_timesteps"] == 150 and entry["policy"] == "GraphPolicy"
    policy_kwargs = evaluate_string(entry["policy_kwargs"])
    extractor = policy_kwargs["features_extractor_kwargs"]
    assert extractor["negative_slope"] == 0.1 and extractor["backend"] == "dense"
    assert extractor["pooling"] == best.params["pooling"] and extractor["heads"] == best.params["heads"]
    assert evaluate_string(entry["replay_buffer_kwargs"])["n_sampled_goal"] == best.params["n_sampled_goal"]

    if "matplotlib is not installed" in out.out:
        assert not (folder / "history.png").exists()
    else:
        assert (folder / "history.png").stat().st_size > 0 and (folder / "importance.png").is_file()
    assert set(yaml.safe_load((folder / "importance.json").read_text())["importances"]) <= set(best.params)

    # the train CLI takes the entry as it is
    code = train_main(
        ["-conf", str(best_file), "--env", ENV1, "-f", str(tmp_path / "train"), "-n", "60", "--verbose", "0"]
        + ["--eval-freq", "60", "--eval-episodes", "1", "--device", "cpu"]
    )
    assert code == 0
    (run,) = (tmp_path / "train" / "sac").iterdir()
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["hyperparams"]["gamma"] == best.params["gamma"]
    assert isinstance(SAC.load(run / "model.zip", env=make_env(ENV1)).policy, GraphSACPolicy)

    # the same command resumes the study, without repeating its first random trial
    assert main(tune_argv(tmp_path, "--n-trials", "1", "--seed", "3", "--verbose", "0")) == 0
    trials = load(tmp_path).trials
    assert len(trials) == 3 and len(read_csv(folder / "trials.csv")) == 3
    assert trials[2].params["learning_rate"] != trials[0].params["learning_rate"]


def test_a_trials_merged_policy_kwargs_keep_the_graph_extractor(tmp_path):
    # MultiInputPolicy + our extractor: what rl-zoo3's sampler would replace
    args = tiny_args(
        tmp_path,
        policy="MultiInputPolicy",
        policy_kwargs="dict(net_arch=[16], features_extractor_class=GraphFeaturesExtractor, "
        "features_extractor_kwargs=dict(embed_dim=32, heads=2, n_rounds=1, negative_slope=0.1))",
    )
    base = Base.load(args)
    params = {"embed_dim": 16, "heads": 1, "n_rounds": 1, "layer_norm": False, "pooling": "mean", "batch_size": 16}
    trial = optuna.trial.FixedTrial(params)
    train_args = Objective(args, base, print).train_args(trial, params)
    assert train_args.eval_freq == 150 // 5 and train_args.save_freq == 0
    kwargs = train_args.hyperparams["policy_kwargs"]
    assert kwargs["features_extractor_class"] is GraphFeaturesExtractor
    assert kwargs["features_extractor_kwargs"] == {
        "embed_dim": 16,
        "heads": 1,
        "n_rounds": 1,
        "negative_slope": 0.1,
        "layer_norm": False,
        "pooling": "mean",
    }
    trainer = start(train_args)
    try:
        extractor = trainer.model.policy.actor.features_extractor
        assert isinstance(extractor, GraphFeaturesExtractor) and extractor.features_dim == 16
        assert isinstance(trainer.model.policy.critic.features_extractor, GraphFeaturesExtractor)
    finally:
        trainer.close()


class PruneAll(optuna.pruners.BasePruner):
    def prune(self, study, trial):
        return True


def test_a_pruned_trial_stops_at_its_first_evaluation_with_a_reason(tmp_path):
    args = tiny_args(
        tmp_path,
        args=dict(n_timesteps=150, n_evaluations=2, eval_episodes=1, device="cpu", verbose=0),
    )
    study = optuna.create_study(direction="maximize", pruner=PruneAll())
    study.optimize(Objective(args, Base.load(args), print), n_trials=1)
    (trial,) = study.trials
    assert trial.state.name == "PRUNED"
    assert trial.user_attrs["pruned_reason"].startswith("median pruner at evaluation 1 (step 75)")
    history = yaml.safe_load((Path(trial.user_attrs["run_dir"]) / "stage_history.json").read_text())
    assert [e["step"] for e in history[0]["evaluations"]] == [75]


def test_diverging_trials_are_pruned_with_the_reason_and_the_study_goes_on(tmp_path, monkeypatch, capsys):
    calls = []
    original = GraphSAC.train  # the CLI's SAC

    def diverging_train(self, gradient_steps, batch_size=64):
        calls.append(self.num_timesteps)
        if len(calls) > 3:
            raise ValueError(
                "Expected parameter loc (Tensor of shape (16, 4)) of distribution Normal(loc: torch.Size([16, 4]), "
                "scale: torch.Size([16, 4])) to satisfy the constraint Real(), but found invalid values:\n"
                "tensor([[nan]])"
            )
        return original(self, gradient_steps, batch_size)

    monkeypatch.setattr(GraphSAC, "train", diverging_train)
    assert main(tune_argv(tmp_path, "--n-trials", "2")) == 0
    study = load(tmp_path)
    assert [t.state.name for t in study.trials] == ["PRUNED", "PRUNED"]
    reason = study.trials[0].user_attrs["pruned_reason"]
    assert re.match(r"diverged at step \d+: ValueError: Expected parameter loc", reason), reason
    out = capsys.readouterr().out
    assert "trial 0 pruned: diverged at step" in out and "no complete trial yet" in out
    rows = read_csv(study_folder(tmp_path) / "trials.csv")
    assert rows[1]["pruned_reason"].startswith("diverged")
    assert not (study_folder(tmp_path) / "best_hyperparams.yml").exists()


def test_other_errors_in_a_trial_are_not_hidden(tmp_path, monkeypatch):
    def broken_train(self, gradient_steps, batch_size=64):
        raise RuntimeError("a bug, not a divergence")

    monkeypatch.setattr(GraphSAC, "train", broken_train)
    with pytest.raises(RuntimeError, match="a bug"):
        main(tune_argv(tmp_path, "--n-trials", "2", "--verbose", "0"))
    assert [t.state.name for t in load(tmp_path).trials] == ["FAIL"]


def test_divergence_checks():
    layer = torch.nn.Linear(2, 2)
    model = SimpleNamespace(policy=layer, log_ent_coef=torch.zeros(1))
    assert divergence_reason(model, {"success_rate": 0.0, "mean_reward": -5.0}) is None
    assert divergence_reason(model, {"mean_reward": float("nan")}) == "evaluation mean_reward is nan"
    model.log_ent_coef = torch.tensor([float("inf")])
    assert divergence_reason(model) == "non-finite entropy coefficient"
    with torch.no_grad():
        layer.bias[0] = float("nan")
    assert divergence_reason(model) == "non-finite weights in bias"
    assert divergence_error(ValueError("found invalid values: tensor([nan])")).startswith("ValueError: found invalid")
    assert divergence_error(RuntimeError("loss is NaN")) is not None
    assert divergence_error(ValueError("invalid literal for int()")) is None
    assert divergence_error(KeyError("nan")) is None


# ------------------------------------------------------------------ exports
def test_expressions_read_back_as_the_same_objects():
    value = {
        "net_arch": dict(pi=[16], qf=[32]),
        "activation_fn": torch.nn.ReLU,
        "features_extractor_class": GraphFeaturesExtractor,
        "features_extractor_kwargs": {"embed_dim": 16, "pooling": "max", "layer_norm": False, "negative_slope": 0.25},
        "optimizer_class": torch.optim.AdamW,
        "optimizer_kwargs": {"betas": (0.9, 0.99), "eps": 1e-07},
        "odd keys": {1: None},
    }
    text = to_expression(value)
    assert "nn.ReLU" in text and "GraphFeaturesExtractor" in text
    assert evaluate_string(text) == value
    with pytest.raises(TypeError, match="cannot write"):
        to_expression(object())


def test_best_entry_of_a_python_config_is_plain_yaml_that_resolves_the_same(tmp_path):
    conf = tmp_path / "conf.py"
    conf.write_text(
        "from torch import nn\nfrom stable_baselines3 import HerReplayBuffer\n"
        "from sb3_blocks.models import GraphSACPolicy\n"
        "hyperparams = {'default': dict(policy=GraphSACPolicy, n_timesteps=3e5, replay_buffer_class=HerReplayBuffer,\n"
        "    policy_kwargs=dict(net_arch=[16], activation_fn=nn.ReLU,\n"
        "        features_extractor_kwargs=dict(embed_dim=16, activation_fn=nn.Tanh)))}\n"
    )
    base = Base.load(TuneArgs(env=ENV1, conf_file=str(conf), n_timesteps=100))
    params = {"embed_dim": 32, "heads": 4, "n_sampled_goal": 2, "learning_rate": 1e-4}
    entry = yaml.safe_load(yaml.safe_dump(best_entry(base, params)))
    assert entry["n_timesteps"] == 300000
    resolved = resolve(entry, SAC)
    assert resolved["policy"] is GraphSACPolicy and resolved["learning_rate"] == 1e-4
    assert resolved["policy_kwargs"] == {
        "net_arch": [16],
        "activation_fn": torch.nn.ReLU,
        "features_extractor_kwargs": {"embed_dim": 32, "activation_fn": torch.nn.Tanh, "heads": 4},
    }
    assert resolved["replay_buffer_kwargs"] == {"n_sampled_goal": 2}


def test_the_median_pruner_spares_the_first_third_of_the_evaluations():
    args = TuneArgs(env=ENV1, n_evaluations=6, n_startup_trials=1)
    study = optuna.create_study(direction="maximize", pruner=make_pruner(args))
    good = study.ask()
    for step in range(1, 7):
        good.report(1.0, step)
    study.tell(good, 1.0)
    poor = study.ask()
    for step in range(1, 7):
        poor.report(0.0, step)
        assert poor.should_prune() == (step > 2), step


def test_split_trials():
    assert split_trials(5, 2) == [3, 2] and split_trials(1, 3) == [1, 0, 0] and split_trials(None, 2) == [None, None]


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize(
    "extra, message",
    [
        (["--algo", "ppo"], "unknown algo 'ppo'"),
        (["--curriculum", "x.yml"], "give exactly one of --env and --curriculum"),
        (["--n-evaluations", "0"], "n_evaluations must be >= 1"),
        (["-n", "3", "--n-evaluations", "4"], "must be at least n_evaluations"),
        (["--space", "missing.yml"], "search-space file not found"),
        (["-params", "batchsize:16"], "unknown hyperparameter 'batchsize'"),
        (["--storage", "nosuchdb://x/y"], "cannot open storage nosuchdb://x/y"),
        (["--study-name", "a/b"], "must not contain path separators"),
        (["--network", "gcn"], "unknown network 'gcn'"),
    ],
)
def test_bad_flags_give_one_error_line_and_exit_2(tmp_path, capsys, extra, message):
    assert main(tune_argv(tmp_path, *extra)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1, err


def test_a_study_resumed_with_another_budget_is_refused(tmp_path, capsys):
    assert main(tune_argv(tmp_path, "--n-trials", "0", "--verbose", "0")) == 0
    assert main(tune_argv(tmp_path, "--n-trials", "0", n_timesteps=100)) == 2
    assert "was created with n_timesteps=150, this sweep has n_timesteps=100" in capsys.readouterr().err


# ------------------------------------------------------------------ workers
def run_worker(tmp_path, *extra, storage=None, n_timesteps=100, env=None):
    """A ``python -m sb3_blocks.tune`` OS process (what each machine of a sweep runs), with
    ``env`` added to its environment."""
    argv = tune_argv(
        tmp_path, "--sampler", "random", "--pruner", "none", "--verbose", "0", *extra, n_timesteps=n_timesteps
    )
    if storage:
        argv += ["--storage", storage]
    return subprocess.Popen(
        [sys.executable, "-m", "sb3_blocks.tune", *argv],
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def check_four_trials(study, folder):
    assert sorted(t.number for t in study.trials) == [0, 1, 2, 3]
    assert {t.state.name for t in study.trials} == {"COMPLETE"}
    run_dirs = {t.user_attrs["run_dir"] for t in study.trials}
    assert len(run_dirs) == 4 and all((Path(d) / "model.zip").is_file() for d in run_dirs)
    assert len(read_csv(folder / "trials.csv")) == 4


def test_two_worker_processes_share_one_journal_file(tmp_path, capsys):
    # --n-jobs 2: two spawned OS processes run the trials against the study's journal file
    extra = ["--n-jobs", "2", "--n-trials", "4", "--sampler", "random", "--pruner", "none"]
    # 60 steps: below learning_starts, so no gradient step; the storage is what is tested
    assert main(tune_argv(tmp_path, *extra, n_timesteps=60, n_evaluations=1)) == 0
    folder = study_folder(tmp_path)
    check_four_trials(load(tmp_path), folder)
    out = capsys.readouterr()
    assert sum(f"trial {n} complete" in out.out for n in range(4)) == 4 and "4/4" in out.err
    distinct = {tuple(sorted(t.params.items())) for t in load(tmp_path).trials}
    assert len(distinct) == 4  # the workers' samplers are seeded apart


def test_exports_written_into_one_folder_at_once_do_not_collide(tmp_path):
    """Independent tune processes export into one study folder at the end of every trial:
    each writes its own temporary file, so neither loses its rename to the other's."""
    study = optuna.create_study()
    study.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=3)
    errors = []

    def export_repeatedly():
        try:
            for _ in range(40):
                write_trials_csv(study, tmp_path / "trials.csv")
        except Exception as error:  # collected: a thread's exception would not fail the test
            errors.append(error)

    threads = [threading.Thread(target=export_repeatedly) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    assert [path.name for path in tmp_path.iterdir()] == ["trials.csv"]  # no temporary file left
    assert len(read_csv(tmp_path / "trials.csv")) == 3


def test_independent_tune_processes_share_one_journal_file(tmp_path):
    # what several terminals (or a job array on one machine) do: the same command, its own seed
    workers = [run_worker(tmp_path, "--n-trials", "2", "--seed", str(seed)) for seed in (1, 2)]
    for worker in workers:
        _, err = worker.communicate(timeout=300)
        assert worker.returncode == 0, err
    # the journal replays cleanly in a fresh process, which writes the exports of all four
    assert main(tune_argv(tmp_path, "--n-trials", "0", "--verbose", "0", n_timesteps=100)) == 0
    check_four_trials(load(tmp_path), study_folder(tmp_path))


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used with Study.optimize")
def test_a_stale_trial_is_failed_queued_again_and_counted_once(tmp_path, monkeypatch):
    # a database storage without a server: SQLite, heartbeats every second, stale after 3 s
    monkeypatch.setenv(HEARTBEAT_ENV, "1")
    storage = open_storage(f"sqlite:///{tmp_path / 'study.db'}", tmp_path)
    study = optuna.create_study(storage=storage, direction="maximize")
    finished = study.ask()
    finished.suggest_int("x", 0, 9)
    study.tell(finished, 1.0)
    dead = study.ask()
    x = dead.suggest_int("x", 0, 9)
    storage.record_heartbeat(dead._trial_id)  # its worker beat once, then died
    assert count_trials(study) == 2
    lines, start = [], time.monotonic()
    wait_for_running_trials(study, 0.2, lines.append)
    assert time.monotonic() - start >= 2 and lines == ["waiting for trial(s) 1 of other workers to end"]
    assert [t.state.name for t in study.trials] == ["COMPLETE", "FAIL", "WAITING"]
    assert study.trials[2].params == {"x": x} and study.trials[2].system_attrs["failed_trial"] == 1
    assert count_trials(study) == 1  # the failed trial counts as its rerun, not yet run
    rerun = study.ask()
    assert rerun.number == 2 and rerun.suggest_int("x", 0, 9) == x
    study.tell(rerun, 0.5)
    assert count_trials(study) == 2


def test_a_bad_heartbeat_variable_gives_one_error_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(HEARTBEAT_ENV, "0.5")
    assert main(tune_argv(tmp_path, "--n-trials", "0", "--storage", f"sqlite:///{tmp_path / 'study.db'}")) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {HEARTBEAT_ENV} must be a whole number of seconds >= 1, got '0.5'", err


# ------------------------------------------------------------------ PostgreSQL
def _postgres_bin():
    found = shutil.which("initdb")
    candidates = [os.path.dirname(os.path.realpath(found))] if found else []
    candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)
    for folder in candidates:
        if all(os.access(os.path.join(folder, name), os.X_OK) for name in ("initdb", "pg_ctl", "postgres")):
            return folder
    return None


def _install_postgres():
    """Install the server with apt where this test run may (root, apt-get); else why not."""
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        return "no PostgreSQL server (initdb, pg_ctl) and no root apt-get to install one"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    try:
        subprocess.run(["apt-get", "update", "-qq"], env=env, check=True, capture_output=True, timeout=300)
        subprocess.run(
            ["apt-get", "install", "-y", "-qq", "--no-install-recommends", "postgresql"],
            env=env,
            check=True,
            capture_output=True,
            timeout=600,
        )
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired) as error:
        return f"apt-get install postgresql failed: {error}"
    return None


def _free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def postgres_url():
    """A throw-away PostgreSQL server on 127.0.0.1 (trust auth), stopped and removed afterwards."""
    try:
        import psycopg2  # noqa: F401
    except ImportError:
        pytest.skip("no PostgreSQL driver: pip install psycopg2-binary")
    folder = _postgres_bin()
    if folder is None:
        reason = _install_postgres()
        folder = _postgres_bin()
        if folder is None:
            pytest.skip(reason or "apt-get installed postgresql but no initdb / pg_ctl was found")
    as_user = []
    root = tempfile.mkdtemp(prefix="sb3_blocks_pg_")
    if os.geteuid() == 0:  # the server refuses to run as root
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            shutil.rmtree(root)
            pytest.skip("running as root and there is no 'postgres' user to run the server")
        shutil.chown(root, "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    data, port = os.path.join(root, "data"), _free_port()
    pg_ctl = os.path.join(folder, "pg_ctl")
    try:
        subprocess.run(
            [*as_user, os.path.join(folder, "initdb"), "-D", data, "-A", "trust", "-U", "postgres", "--no-sync"],
            check=True,
            capture_output=True,
            timeout=120,
        )
        options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off"
        subprocess.run(
            [*as_user, pg_ctl, "-D", data, "-l", os.path.join(root, "log"), "-w", "-t", "60", "-o", options, "start"],
            check=True,
            capture_output=True,
            timeout=120,
        )
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired) as error:
        detail = getattr(error, "stderr", b"") or b""
        shutil.rmtree(root, ignore_errors=True)
        pytest.skip(f"could not start a PostgreSQL server: {error} {detail.decode(errors='replace')[-300:]}")
    try:
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", data, "-m", "immediate", "stop"], capture_output=True, timeout=60)
        shutil.rmtree(root, ignore_errors=True)


def test_worker_processes_share_one_postgresql_study(tmp_path, postgres_url):
    # two machines: each runs the same command (its own seed and log folder) against one URL
    machines = [tmp_path / "machine1", tmp_path / "machine2"]
    workers = [
        run_worker(folder, "--n-trials", "2", "--seed", str(seed), storage=postgres_url)
        for seed, folder in enumerate(machines)
    ]
    for worker in workers:
        _, err = worker.communicate(timeout=300)
        assert worker.returncode == 0, err
    assert not (study_folder(machines[0]) / "study.journal").exists()
    # either machine exports all four trials; --n-jobs uses the same storage from its workers
    export_only = tune_argv(
        machines[0], "--n-trials", "0", "--verbose", "0", "--storage", postgres_url, n_timesteps=100
    )
    assert main(export_only) == 0
    study = load(machines[0], storage=postgres_url)
    assert sorted(t.number for t in study.trials) == [0, 1, 2, 3]
    assert {t.state.name for t in study.trials} == {"COMPLETE"}
    assert len(read_csv(study_folder(machines[0]) / "trials.csv")) == 4
    extra = ["--n-jobs", "2", "--n-trials", "2", "--max-total-trials", "5", "--verbose", "0"]
    assert main(tune_argv(machines[0], *extra, "--storage", postgres_url, n_timesteps=100)) == 0
    assert len(load(machines[0], storage=postgres_url).trials) == 5  # capped by --max-total-trials


def running_trial_of(url, name, folder, deadline, process):
    """The RUNNING trial of study ``name`` whose run folder is under ``folder`` (polled until
    ``deadline``, while ``process`` lives)."""
    storage = optuna.storages.RDBStorage(url)
    prefix = str(folder / "logs") + os.sep
    while True:
        assert time.monotonic() < deadline, f"no trial of {folder} started running"
        assert process.poll() is None, process.communicate()[1]
        if name in [s.study_name for s in optuna.get_all_study_summaries(storage)]:
            study = optuna.load_study(study_name=name, storage=storage)
            for trial in study.get_trials(states=(optuna.trial.TrialState.RUNNING,)):
                if trial.user_attrs.get("run_dir", "").startswith(prefix):
                    return trial
        time.sleep(0.2)


def test_a_killed_workers_trial_fails_and_is_rerun_so_the_study_completes_its_budget(tmp_path, postgres_url):
    # two machines, the same command; heartbeats every second, stale after 3 s (default 60 s / 3 min)
    name, machines = "killed_worker", [tmp_path / "survivor", tmp_path / "victim"]
    extra = ["--max-total-trials", "3", "--study-name", name]
    workers = []

    def launch(seed):
        env = {HEARTBEAT_ENV: "1"}
        workers.append(
            run_worker(machines[seed], *extra, "--seed", str(seed), storage=postgres_url, n_timesteps=300, env=env)
        )
        return workers[-1]

    try:
        # the victim's trial trains (frozen by SIGSTOP until the survivor trains too), then SIGKILL:
        # no tell(), no more heartbeats
        victim = launch(1)
        killed = running_trial_of(postgres_url, name, machines[1], time.monotonic() + 180, victim)
        victim.send_signal(signal.SIGSTOP)
        survivor = launch(0)
        running_trial_of(postgres_url, name, machines[0], time.monotonic() + 180, survivor)
        victim.kill()
        victim.communicate(timeout=60)
        assert victim.returncode == -signal.SIGKILL
        _, err = survivor.communicate(timeout=300)
        assert survivor.returncode == 0, err
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
                worker.communicate()
    trials = sorted(load(machines[0], storage=postgres_url).trials, key=lambda t: t.number)
    # the budget is 3 trials that ran to their end; the killed one is there too, failed
    assert sorted(t.state.name for t in trials) == ["COMPLETE", "COMPLETE", "COMPLETE", "FAIL"]
    (failed,) = [t for t in trials if t.state.name == "FAIL"]
    assert failed.number == killed.number and failed.params == killed.params
    assert failed.datetime_complete is not None
    # the survivor ran it again, once, with the same parameters, in its own run folder
    (rerun,) = [t for t in trials if t.system_attrs.get("failed_trial") == killed.number]
    assert rerun.state.name == "COMPLETE" and rerun.number > killed.number and rerun.params == killed.params
    assert rerun.user_attrs["run_dir"].startswith(str(machines[0] / "logs") + os.sep)
    assert (Path(rerun.user_attrs["run_dir"]) / "model.zip").is_file()
    assert count_trials(load(machines[0], storage=postgres_url)) == 3
    # the exports name the trial each rerun stands for
    export_only = ["--n-trials", "0", "--verbose", "0", "--study-name", name, "--storage", postgres_url]
    assert main(tune_argv(machines[0], *export_only, n_timesteps=300)) == 0
    rows = {int(r["number"]): r for r in read_csv(study_folder(machines[0]) / "trials.csv")}
    assert rows[failed.number]["state"] == "FAIL" and rows[rerun.number]["retry_of"] == str(killed.number)
    assert [r["retry_of"] for n, r in sorted(rows.items()) if n != rerun.number] == ["", "", ""]


def test_a_curriculum_sweep_scores_stage_plus_success_and_keys_the_entry_by_the_first_stage(tmp_path):
    curriculum = tmp_path / "curriculum.yml"
    curriculum.write_text(yaml.safe_dump({"threshold": 0.5, "stages": [{"env": ENV1}, {"env": ENV1}]}))
    argv = [a for a in tune_argv(tmp_path, "--n-trials", "1", "--verbose", "0") if a not in ("--env", ENV1)]
    assert main([*argv, "--curriculum", str(curriculum)]) == 0
    folder = study_folder(tmp_path)
    assert folder.name == "sac_curriculum"
    (trial,) = load(tmp_path).trials
    history = yaml.safe_load((Path(trial.user_attrs["run_dir"]) / "stage_history.json").read_text())
    last = history[-1]["evaluations"][-1]["success_rate"] if history[-1]["evaluations"] else None
    assert last is None or trial.value == pytest.approx(len(history) - 1 + last)
    assert list(yaml.safe_load((folder / "best_hyperparams.yml").read_text())) == [ENV1]
    assert "--curriculum" in (folder / "best_hyperparams.yml").read_text().splitlines()[3]


def test_a_curriculum_trial_trains_its_sampled_settings_in_stages_that_set_their_own(tmp_path):
    """A stage's own learning_rate would win over the trial's (-params semantics): the trial
    passes its sampled stage settings as --stage-params, so it trains with what it reports."""
    curriculum = tmp_path / "curriculum.yml"
    stage = {"env": ENV1, "hyperparams": {"learning_rate": 0.01, "train_freq": 2}}
    curriculum.write_text(yaml.safe_dump({"threshold": 0.5, "stages": [stage]}))
    args = dataclasses.replace(tiny_args(tmp_path), env=None, curriculum=str(curriculum))
    base = Base.load(args)
    params = {"learning_rate": 0.0005, "batch_size": 16, "embed_dim": 16}
    train_args = Objective(args, base, print).train_args(optuna.trial.FixedTrial(params), params)
    assert train_args.stage_hyperparams == {"learning_rate": 0.0005, "batch_size": 16}
    trainer = start(train_args)
    try:
        assert trainer.curriculum.stages[0].hyperparams == {"learning_rate": 0.0005, "train_freq": 2, "batch_size": 16}
    finally:
        trainer.close()


def test_help_names_every_flag(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for flag in (
        "--env", "--algo", "--n-timesteps", "--n-trials", "--max-total-trials", "--n-jobs", "--sampler", "--pruner",
        "--n-startup-trials", "--n-evaluations", "--eval-episodes", "--storage", "--study-name", "--seed",
        "--log-folder", "-conf", "--curriculum", "-params", "--space", "--network",
    ):  # fmt: skip
        assert flag in text, flag


def test_a_study_resumed_with_another_space_is_refused(tmp_path, capsys):
    assert main(tune_argv(tmp_path, "--n-trials", "0", "--verbose", "0")) == 0
    other = tmp_path / "other_space.yml"
    other.write_text("batch_size: [32]\n")
    argv = tune_argv(tmp_path, "--n-trials", "0")
    argv[argv.index("--space") + 1] = str(other)
    assert main(argv) == 2
    assert (
        "was created with another search space (batch_size, embed_dim, heads, n_rounds, n_sampled_goal, train_freq"
        in (capsys.readouterr().err)
    )


def test_network_flag_tunes_that_core_and_a_resumed_study_keeps_it(tmp_path, capsys):
    args = tiny_args(tmp_path, args=dict(network="deepset"))
    with pytest.warns(
        UserWarning, match=r"network 'deepset' does not take heads=2, negative_slope=0.1, backend='dense'"
    ):
        base = Base.load(args)
    assert study_attributes(args, base)["network"] == "deepset"
    # DeepSet has no heads: only what it takes is sampled, and a trial builds it with the
    # base entry's other extractor settings.
    params = {"embed_dim": 16, "n_rounds": 1, "batch_size": 16}
    train_args = Objective(args, base, print).train_args(optuna.trial.FixedTrial(params), params)
    assert train_args.network == "deepset"
    trainer = start(train_args)
    try:
        policy = trainer.model.policy
        assert policy.actor.features_extractor.network == "deepset"
        assert any(isinstance(m, DeepSetNetwork) for m in policy.critic.modules())
    finally:
        trainer.close()
    entry = best_entry(base, params)
    assert "network='deepset'" in entry["policy_kwargs"] and "embed_dim=16" in entry["policy_kwargs"]
    # GATv2's own settings in the base entry (heads, negative_slope, backend) do not go to DeepSet.
    assert "heads" not in entry["policy_kwargs"] and "negative_slope" not in entry["policy_kwargs"]
    # A study made for one network is not continued with another.
    with pytest.warns(UserWarning, match="does not take"):
        assert main(tune_argv(tmp_path, "--n-trials", "0", "--verbose", "0", "--network", "deepset")) == 0
        assert main(tune_argv(tmp_path, "--n-trials", "0", "--network", "mhsa")) == 2
    assert "was created with network='deepset', this sweep has network='mhsa'" in capsys.readouterr().err
