"""A hyperparameter sweep: storage, sampler and pruner, the objective, worker processes, exports.

:func:`tune` is what ``python -m sb3_blocks.tune`` calls.  A study lives in
``LOG_FOLDER/STUDY_NAME/``::

    study.journal           the Optuna journal (default storage; several processes may share it)
    trials/trial_<n>/<algo>/<run>/   each trial's run folder (see sb3_blocks.training.trainer),
                            without its checkpoints/ (the replay buffer), which are deleted
    best_hyperparams.yml    the best trial as an entry of hyperparams/<algo>.yml, keyed by env id
    trials.csv              every trial: state, value, parameters, pruning reason, rerun of, host, run folder
    importance.json         parameter importances (fANOVA with scikit-learn, else PED-ANOVA)
    history.png, importance.png   Optuna's plots, where matplotlib is installed

**Objective**: the success rate of the last evaluation (``eval_episodes`` deterministic
episodes); with a curriculum, the index of the current stage plus that success rate (so
reaching a later stage always counts more).  It is reported after each of the
``n_evaluations`` evaluations (every ``n_timesteps // n_evaluations`` env steps) so that the
pruner can stop a poor trial.  A trial that diverges (non-finite weights or evaluation, or a
NaN error from torch during ``learn``) is marked pruned with the reason in its
``pruned_reason`` user attribute and in the log; the study goes on.

**Storage**: by default an Optuna journal file in the study folder, safe for several
worker processes on one machine (``--n-jobs`` or several ``python -m sb3_blocks.tune``
processes); any SQLAlchemy URL (``postgresql://user:password@host/db``) for workers on
several machines sharing one study; there, the trial of a worker that died is failed once its
heartbeat is stale and run again by another worker (:func:`open_storage`).  Studies resume:
the same name and storage continue the same study, which must have been created for the same
algorithm, env, network, budget, number of evaluations and search space.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import multiprocessing
import os
import queue as queue_module
import random
import re
import shutil
import socket
import sys
import time
import traceback
import warnings
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import yaml

from sb3_blocks.training.config import (
    ConfigError,
    algorithms,
    evaluate_string,
    load_file,
    network_of,
    plain,
    resolve,
    select_entry,
    with_network,
)
from sb3_blocks.tuning import samplers
from sb3_blocks.tuning.samplers import SearchSpace

SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "halving", "none")
JOURNAL_FILE = "study.journal"
BEST_FILE = "best_hyperparams.yml"
TRIALS_FILE = "trials.csv"
#: Study attributes that must match when a study is resumed.
STUDY_KEYS = ("algo", "target", "network", "n_timesteps", "n_evaluations", "space")
#: Tries to open a database whose tables another worker may be creating at the same moment.
RDB_ATTEMPTS = 5
#: Seconds between the heartbeats of a running trial in a database storage (default); this
#: environment variable changes it.
HEARTBEAT_INTERVAL = 60
HEARTBEAT_ENV = "SB3_BLOCKS_TUNE_HEARTBEAT"
#: A running trial whose worker has not beaten for this many intervals is failed as stale.
GRACE_INTERVALS = 3
#: How many times the trial of a worker that died is run again (with the same parameters).
MAX_RETRY = 1


class TuneError(RuntimeError):
    """A sweep that could not finish (e.g. a worker process died); the message says why."""


@dataclasses.dataclass
class TuneArgs:
    """Arguments of a sweep (the CLI's flags, with rl-zoo3's ``-optimize`` names).

    :param env: env id to tune on (give this or ``curriculum``)
    :param algo: ``sac`` (default), ``td3`` or ``tqc``
    :param n_timesteps: env steps per trial (default: the config's ``n_timesteps``)
    :param n_trials: trials this invocation runs, split over its ``n_jobs`` workers (default:
        20, or until ``max_total_trials`` where that is given); 0 only writes the exports
    :param max_total_trials: stop once the study (all workers, all machines) holds this many
        trials, running ones included
    :param n_jobs: worker processes on this machine
    :param sampler: ``tpe`` (multivariate TPE) or ``random``
    :param pruner: ``median``, ``halving`` (successive halving) or ``none``
    :param n_startup_trials: trials sampled at random, and not pruned by the median pruner,
        before TPE / pruning start
    :param n_evaluations: evaluations per trial (reported to the pruner)
    :param eval_episodes: episodes per evaluation
    :param storage: a journal file path or an SQLAlchemy URL (default:
        ``log_folder/study_name/study.journal``)
    :param study_name: default ``<algo>_<env id or curriculum name>``
    :param seed: seed of the trials' training and (with the worker index and the study's
        size when the worker joins) of the sampler
    :param log_folder: the study goes to ``log_folder/study_name``
    :param conf_file: base hyperparameter file (default ``hyperparams/<algo>.yml``)
    :param curriculum: tune over a curriculum file instead of one env
    :param hyperparams: fixed overrides of the config entry (as ``-params`` of the train CLI)
    :param network: relational core of the graph policy (as ``--network`` of the train CLI);
        default: the base entry's
    :param env_kwargs: training env constructor arguments
    :param space: a search-space file (see :mod:`sb3_blocks.tuning.samplers`)
    :param device: ``auto``, ``cpu`` or ``cuda``
    :param verbose: 0 quiet, 1 a progress bar and a line per trial, 2 also each trial's
        training lines and Optuna's log
    """

    env: Optional[str] = None
    algo: str = "sac"
    n_timesteps: Optional[int] = None
    n_trials: Optional[int] = None
    max_total_trials: Optional[int] = None
    n_jobs: int = 1
    sampler: str = "tpe"
    pruner: str = "median"
    n_startup_trials: int = 5
    n_evaluations: int = 5
    eval_episodes: int = 10
    storage: Optional[str] = None
    study_name: Optional[str] = None
    seed: int = 0
    log_folder: str = "logs/tune"
    conf_file: Optional[str] = None
    curriculum: Optional[str] = None
    hyperparams: Dict[str, Any] = dataclasses.field(default_factory=dict)
    network: Optional[str] = None
    env_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)
    space: Optional[str] = None
    device: str = "auto"
    verbose: int = 1


# -------------------------------------------------------------- the base entry
@dataclasses.dataclass
class Base:
    """The configuration every trial starts from.

    :param conf_file: the hyperparameter file
    :param target: the env id (or the first curriculum stage's), the key of the exported entry
    :param name: the env id or the curriculum file's stem (default study name)
    :param raw: the file's entry with the fixed overrides, as written (strings unresolved)
    :param resolved: the same, resolved to objects
    :param n_timesteps: env steps per trial
    :param eval_freq: env steps between evaluations (``n_timesteps // n_evaluations``)
    :param space: the search space
    """

    conf_file: str
    target: str
    name: str
    raw: Dict[str, Any]
    resolved: Dict[str, Any]
    n_timesteps: int
    eval_freq: int
    space: SearchSpace

    @classmethod
    def load(cls, args: TuneArgs) -> Base:
        """Read and check the configuration of a sweep.

        :param args: the sweep's arguments
        :raises ConfigError: for an unknown algorithm, env or key, a missing file, or budgets
            that do not fit
        """
        from sb3_blocks.resources import config_file
        from sb3_blocks.training.curriculum import Curriculum
        from sb3_blocks.training.trainer import check_env_id

        algos = algorithms()
        if args.algo not in algos:
            raise ConfigError(f"unknown algo {args.algo!r}; valid: {', '.join(sorted(algos))}")
        if bool(args.env) == bool(args.curriculum):
            raise ConfigError("give exactly one of --env and --curriculum")
        if args.env:
            check_env_id(args.env)
            target, name = args.env, args.env
        else:
            assert args.curriculum is not None
            curriculum = Curriculum.from_file(config_file(args.curriculum, "curriculum/paper.yml"))
            target, name = curriculum.stages[0].env, Path(args.curriculum).stem
        conf_file = config_file(args.conf_file, f"{args.algo}.yml")
        raw = with_network({**select_entry(load_file(conf_file), target, conf_file), **args.hyperparams}, args.network)
        resolved = resolve(raw, algos[args.algo])
        n_timesteps = int(args.n_timesteps if args.n_timesteps is not None else resolved.get("n_timesteps", 100_000))
        if n_timesteps < args.n_evaluations:
            raise ConfigError(
                f"n_timesteps per trial ({n_timesteps}) must be at least n_evaluations ({args.n_evaluations})"
            )
        space = SearchSpace.from_file(args.space) if args.space else SearchSpace()
        return cls(conf_file, target, name, raw, resolved, n_timesteps, n_timesteps // args.n_evaluations, space)


def check_args(args: TuneArgs) -> None:
    """Validate the flags that need no file.

    :param args: the sweep's arguments
    :raises ConfigError: naming the first bad value
    """
    if args.sampler not in SAMPLERS:
        raise ConfigError(f"unknown sampler {args.sampler!r}; valid: {', '.join(SAMPLERS)}")
    if args.pruner not in PRUNERS:
        raise ConfigError(f"unknown pruner {args.pruner!r}; valid: {', '.join(PRUNERS)}")
    for name in ("n_jobs", "n_evaluations", "eval_episodes"):
        if getattr(args, name) < 1:
            raise ConfigError(f"{name} must be >= 1, got {getattr(args, name)}")
    for name in ("n_trials", "n_startup_trials", "max_total_trials"):
        value = getattr(args, name)
        if value is not None and value < 0:
            raise ConfigError(f"{name} must be >= 0, got {value}")
    if args.n_timesteps is not None and args.n_timesteps < 1:
        raise ConfigError(f"n_timesteps must be >= 1, got {args.n_timesteps}")


def study_name(args: TuneArgs, base: Base) -> str:
    """The study's name: ``--study-name`` or ``<algo>_<env id or curriculum name>``."""
    return args.study_name or f"{args.algo}_{base.name}"


def study_dir(args: TuneArgs, base: Base) -> Path:
    """``log_folder/study_name``."""
    name = study_name(args, base)
    if "/" in name or "\\" in name or name in (".", ".."):
        raise ConfigError(f"study name {name!r} must not contain path separators")
    return Path(args.log_folder) / name


# --------------------------------------------------------------------- storage
def describe_storage(storage: Optional[str], folder: Path) -> str:
    """A printable form of the storage (URL passwords hidden)."""
    if storage is None:
        return str(folder / JOURNAL_FILE)
    if "://" in storage:
        try:
            from sqlalchemy.engine import make_url

            return make_url(storage).render_as_string(hide_password=True)
        except Exception:  # an unparsable URL fails properly in open_storage
            return storage
    return storage


def uses_heartbeat(storage: Optional[str]) -> bool:
    """Whether :func:`open_storage` gives ``storage`` heartbeats (database URLs do, journal files not)."""
    return storage is not None and "://" in storage


def heartbeat_interval() -> int:
    """Seconds between the heartbeats of a running trial: ``$SB3_BLOCKS_TUNE_HEARTBEAT``, else 60.

    :raises ConfigError: if the variable is not a whole number of seconds >= 1
    """
    text = os.environ.get(HEARTBEAT_ENV, "").strip()
    if not text:
        return HEARTBEAT_INTERVAL
    value = int(text) if text.isdigit() else 0
    if value < 1:
        raise ConfigError(f"{HEARTBEAT_ENV} must be a whole number of seconds >= 1, got {text!r}")
    return value


def _stale_trial_callback() -> Dict[str, Any]:
    """The RDBStorage keyword that runs a dead worker's trial again, under this Optuna's names
    (``heartbeat_stale_trial_callback`` from 4.9 on, ``failed_trial_callback`` before)."""
    import inspect

    import optuna

    storages = optuna.storages
    retry = getattr(storages, "RetryHeartbeatStaleTrialCallback", None) or storages.RetryFailedTrialCallback
    keywords = inspect.signature(storages.RDBStorage.__init__).parameters
    name = "heartbeat_stale_trial_callback" if "heartbeat_stale_trial_callback" in keywords else "failed_trial_callback"
    return {name: retry(max_retry=MAX_RETRY)}


def open_storage(storage: Optional[str], folder: Path) -> Any:
    """The Optuna storage of a study.

    A database storage has heartbeats: a running trial records one every
    :func:`heartbeat_interval` seconds (default 60, ``$SB3_BLOCKS_TUNE_HEARTBEAT``), and one
    whose worker has not beaten for ``GRACE_INTERVALS`` (3) intervals is failed by the next
    worker that starts a trial or stops at ``max_total_trials``.  Such a trial (its worker was
    killed, its machine lost) is queued again with the same parameters, once (``MAX_RETRY``),
    so that the study still runs its budget; a failed trial that was queued again is not
    counted by :func:`count_trials`.

    :param storage: ``None`` (a journal file ``folder/study.journal``), a journal file path,
        or an SQLAlchemy URL (``sqlite:///x.db``, ``postgresql://user:pw@host:5432/db``)
    :param folder: the study folder
    :raises ConfigError: if the database cannot be opened (driver missing, server down, ...),
        or for a bad ``$SB3_BLOCKS_TUNE_HEARTBEAT``
    """
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    if not uses_heartbeat(storage):
        path = Path(storage) if storage else folder / JOURNAL_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    assert storage is not None
    interval = heartbeat_interval()
    try:
        attempt = 0
        while True:
            attempt += 1
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    return optuna.storages.RDBStorage(
                        storage,
                        engine_kwargs={"pool_pre_ping": True},
                        heartbeat_interval=interval,
                        grace_period=GRACE_INTERVALS * interval,
                        **_stale_trial_callback(),
                    )
            except Exception as error:
                # Workers that start together on an empty database race to create Optuna's
                # tables (PostgreSQL: a unique violation in pg_type); the tables are there after.
                if attempt == RDB_ATTEMPTS or type(error).__name__ not in ("IntegrityError", "ProgrammingError"):
                    raise
                time.sleep(0.5 * attempt + random.random())
    except Exception as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ConfigError(
            f"cannot open storage {describe_storage(storage, folder)}: {type(error).__name__}: {first}"
        ) from error


def sampler_seed(seed: int, worker: int = 0, n_existing: int = 0) -> int:
    """The sampler's seed: ``--seed`` mixed with the worker index and the number of trials the
    study held when the worker joined (so that a resumed study does not repeat its first
    random trials).

    :param seed: the ``--seed`` flag
    :param worker: index of the worker process on this machine
    :param n_existing: trials in the study when the worker opened it
    """
    import numpy as np

    return int(np.random.SeedSequence([seed % 2**32, worker, n_existing]).generate_state(1)[0])


def make_sampler(args: TuneArgs, worker: int = 0, n_existing: int = 0) -> Any:
    """TPE (multivariate, constant liar for parallel workers) or random, seeded by
    :func:`sampler_seed`.

    :param args: the sweep's arguments
    :param worker: index of the worker process on this machine
    :param n_existing: trials in the study when the worker opened it
    """
    import optuna

    seed = sampler_seed(args.seed, worker, n_existing)
    if args.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(
            n_startup_trials=args.n_startup_trials, multivariate=True, constant_liar=True, seed=seed
        )


def make_pruner(args: TuneArgs) -> Any:
    """Median (after ``n_startup_trials`` trials, never in the first third of a trial's
    evaluations), successive halving, or none.

    :param args: the sweep's arguments
    """
    import optuna

    if args.pruner == "median":
        # Reports are numbered from 1; steps below n_warmup_steps are never pruned, so the
        # first n_evaluations // 3 evaluations of every trial are exempt.
        return optuna.pruners.MedianPruner(
            n_startup_trials=args.n_startup_trials, n_warmup_steps=args.n_evaluations // 3 + 1
        )
    if args.pruner == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=1, reduction_factor=3)
    return optuna.pruners.NopPruner()


def study_attributes(args: TuneArgs, base: Base) -> Dict[str, Any]:
    """What a study is about (stored with it and compared when it is resumed)."""
    target = base.target if args.env else f"curriculum {base.name} (first stage {base.target})"
    return {
        "algo": args.algo,
        "target": target,
        "network": network_of(base.raw),
        "n_timesteps": base.n_timesteps,
        "n_evaluations": args.n_evaluations,
        "eval_episodes": args.eval_episodes,
        "space": base.space.to_dict(),
    }


def open_study(args: TuneArgs, base: Base, worker: int = 0) -> Any:
    """Create the study or load it (``load_if_exists``), checking that it fits the arguments.

    :param args: the sweep's arguments
    :param base: the base configuration
    :param worker: index of the worker process (seeds the sampler)
    :raises ConfigError: if the storage cannot be opened or the study was made for another
        algorithm, env, network, budget, number of evaluations or search space
    """
    import optuna

    folder = study_dir(args, base)
    storage = open_storage(args.storage, folder)
    name = study_name(args, base)
    try:
        study = optuna.create_study(
            storage=storage,
            study_name=name,
            direction="maximize",
            sampler=make_sampler(args, worker),
            pruner=make_pruner(args),
            load_if_exists=True,
        )
    except Exception as error:
        if isinstance(error, ConfigError):
            raise
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ConfigError(f"cannot open study {name!r} in {describe_storage(args.storage, folder)}: {first}") from error
    wanted = study_attributes(args, base)
    existing = study.user_attrs
    for key in STUDY_KEYS:
        if key == "space" and key in existing and existing[key] != wanted[key]:
            changed = sorted(k for k in wanted[key] if existing[key].get(k) != wanted[key][k])
            raise ConfigError(
                f"study {name!r} in {describe_storage(args.storage, folder)} was created with another search space "
                f"({', '.join(changed)} differ); give the same --space file or another --study-name"
            )
        if key in existing and existing[key] != wanted[key]:
            raise ConfigError(
                f"study {name!r} in {describe_storage(args.storage, folder)} was created with {key}="
                f"{existing[key]!r}, this sweep has {key}={wanted[key]!r}; give another --study-name"
            )
    for key, value in wanted.items():
        if key not in existing:
            study.set_user_attr(key, value)
    study.sampler = make_sampler(args, worker, len(study.get_trials(deepcopy=False)))
    return study


# ------------------------------------------------------------------ divergence
_NAN_PATTERN = re.compile(r"\bnan\b|\binf\b|invalid values|not finite|non-finite", re.IGNORECASE)


def divergence_error(error: BaseException) -> Optional[str]:
    """The reason, if ``error`` is what a diverging network raises (torch distributions with
    NaN parameters raise a ``ValueError`` naming the invalid values); else ``None``.

    :param error: an exception raised during ``learn``
    """
    if isinstance(error, (ValueError, RuntimeError, FloatingPointError)) and _NAN_PATTERN.search(str(error)):
        first = str(error).strip().splitlines()[0]
        return f"{type(error).__name__}: {first[:300]}"
    return None


def divergence_reason(model: Any, result: Optional[Mapping[str, float]] = None) -> Optional[str]:
    """Why ``model`` has diverged (a non-finite weight, entropy coefficient or evaluation), or
    ``None`` while everything is finite.

    :param model: an SB3 model
    :param result: an evaluation result (``success_rate``, ``mean_reward``, ...)
    """
    import torch

    for key, value in (result or {}).items():
        if not math.isfinite(float(value)):
            return f"evaluation {key} is {value}"
    policy = getattr(model, "policy", None)
    if policy is not None:
        for name, parameter in policy.named_parameters():
            if not torch.isfinite(parameter).all():
                return f"non-finite weights in {name}"
    log_ent_coef = getattr(model, "log_ent_coef", None)
    if isinstance(log_ent_coef, torch.Tensor) and not torch.isfinite(log_ent_coef).all():
        return "non-finite entropy coefficient"
    return None


# ------------------------------------------------------------------- objective
Log = Callable[[str], None]


class Objective:
    """One trial: sample, train with evaluations reported to the pruner, return the objective.

    :param args: the sweep's arguments
    :param base: the base configuration
    :param log: where a line about the trial goes
    """

    def __init__(self, args: TuneArgs, base: Base, log: Log) -> None:
        self.args = args
        self.base = base
        self.log = log
        self.folder = study_dir(args, base)

    def train_args(self, trial: Any, params: Mapping[str, Any]) -> Any:
        """The :class:`~sb3_blocks.training.TrainArgs` of a trial.

        :param trial: the Optuna trial (its number names the run folder)
        :param params: the sampled parameters
        """
        from sb3_blocks.training import TrainArgs

        merged = samplers.apply(params, self.base.resolved)
        overrides = {**self.args.hyperparams, **{k: merged[k] for k in samplers.changed_keys(params)}}
        return TrainArgs(
            algo=self.args.algo,
            env=self.args.env,
            curriculum=self.args.curriculum,
            n_timesteps=self.base.n_timesteps,
            log_folder=str(self.folder / "trials" / f"trial_{trial.number:04d}"),
            seed=self.args.seed,
            device=self.args.device,
            conf_file=self.base.conf_file,
            hyperparams=overrides,
            network=self.args.network,
            env_kwargs=dict(self.args.env_kwargs),
            eval_freq=self.base.eval_freq,
            eval_episodes=self.args.eval_episodes,
            save_freq=0,
            keep_checkpoints=1,
            verbose=max(0, self.args.verbose - 1),
        )

    def __call__(self, trial: Any) -> float:
        import optuna

        from sb3_blocks.training.curriculum import evaluate
        from sb3_blocks.training.trainer import start

        params = samplers.sample(trial, self.base.space, self.base.resolved)
        trainer = start(self.train_args(trial, params))
        trial.set_user_attr("run_dir", str(trainer.run_dir))
        trial.set_user_attr("host", socket.gethostname())  # run folders stay on the machine that ran them
        reason: List[str] = []
        n_evaluations = [0]

        def report(trainer: Any, result: Dict[str, float]) -> Optional[bool]:
            n_evaluations[0] += 1
            step = int(trainer.model.num_timesteps)
            diverged = divergence_reason(trainer.model, result)
            if diverged:
                reason.append(f"diverged at step {step}: {diverged}")
                return False
            value = trainer.stage + result["success_rate"]
            trial.report(value, n_evaluations[0])
            if trial.should_prune():
                reason.append(
                    f"{self.args.pruner} pruner at evaluation {n_evaluations[0]} (step {step}): value {value:.3f}"
                )
                return False
            return None

        trainer.evaluation_hooks.append(report)
        try:
            trainer.run()
        except Exception as error:
            diverged = divergence_error(error) or divergence_reason(trainer.model)
            if diverged is None:
                raise
            reason.append(f"diverged at step {int(trainer.model.num_timesteps)}: {diverged}")
        finally:
            shutil.rmtree(trainer.run_dir / "checkpoints", ignore_errors=True)
        if not reason:  # the steps after the last evaluation may have diverged too
            diverged = divergence_reason(trainer.model)
            if diverged:
                reason.append(f"diverged by step {int(trainer.model.num_timesteps)}: {diverged}")
        if reason:
            trial.set_user_attr("pruned_reason", reason[0])
            raise optuna.TrialPruned(reason[0])
        evaluations = trainer.history[trainer.stage]["evaluations"]
        if evaluations:
            success = float(evaluations[-1]["success_rate"])
        else:  # e.g. a curriculum stage that began at the last step
            env = trainer.make_eval_env()
            try:
                success = evaluate(trainer.model, env, self.args.eval_episodes)["success_rate"]
            finally:
                env.close()
        return float(trainer.stage + success)


# ------------------------------------------------------------------- workers
def count_trials(study: Any) -> int:
    """Trials of the study that are finished or running (all workers, all machines); a failed
    trial that was queued again (its worker died, see :func:`open_storage`) counts once, as its
    rerun, when that runs."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    rerun = {number for t in trials for number in t.system_attrs.get("retry_history", ())}
    states = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL, TrialState.RUNNING)
    return sum(t.state in states and not (t.state == TrialState.FAIL and t.number in rerun) for t in trials)


def fail_stale_trials(study: Any) -> None:
    """Fail the running trials whose worker stopped beating (database storages; see
    :func:`open_storage`), which queues them again."""
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


def wait_for_running_trials(study: Any, interval: float, log: Log) -> None:
    """Wait until the trials running now (other workers') have finished or been failed as stale.

    :param study: the study (a database storage, with heartbeats)
    :param interval: seconds between looks
    :param log: where the line saying what this worker waits for goes
    """
    from optuna.trial import TrialState

    waiting = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    if waiting:
        log(f"waiting for trial(s) {', '.join(map(str, sorted(waiting)))} of other workers to end")
    while waiting:
        time.sleep(interval)
        fail_stale_trials(study)
        running = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
        waiting &= running


def describe_trial(trial: Any) -> str:
    """One line about a finished trial."""
    state = trial.state.name.lower()
    if state == "complete":
        params = ", ".join(f"{k}={_short(v)}" for k, v in trial.params.items())
        return f"trial {trial.number} complete: {trial.value:.3f} ({params})"
    if state == "pruned":
        return f"trial {trial.number} pruned: {trial.user_attrs.get('pruned_reason', 'by the pruner')}"
    return f"trial {trial.number} {'failed' if state == 'fail' else state}"


def _short(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def run_trials(
    args: TuneArgs,
    base: Base,
    study: Any,
    n_trials: Optional[int],
    on_trial: Callable[[Any], None],
    log: Log,
) -> None:
    """Run ``n_trials`` trials (``None``: until ``max_total_trials``) in this process.

    With a database storage (heartbeats, see :func:`open_storage`), a worker that reaches
    ``max_total_trials`` while other workers' trials run waits until those have ended before it
    stops: one whose worker died is failed once its heartbeat is stale and queued again, and
    this worker runs it, so that the study completes its budget.

    :param args: the sweep's arguments
    :param base: the base configuration
    :param study: the Optuna study
    :param n_trials: trials to run here
    :param on_trial: called with each finished trial (a ``FrozenTrial``)
    :param log: where lines go
    """
    limit = args.max_total_trials
    heartbeat = uses_heartbeat(args.storage)
    if heartbeat:
        fail_stale_trials(study)  # a dead worker's trial is not counted as running
    if limit is not None and count_trials(study) >= limit:
        log(f"the study already holds {count_trials(study)} trials (--max-total-trials {limit})")
        return
    if n_trials == 0:
        return
    done = [0]

    def callback(study: Any, trial: Any) -> None:
        on_trial(trial)
        done[0] += 1
        if limit is None or count_trials(study) < limit:
            return
        if heartbeat and (n_trials is None or done[0] < n_trials):
            wait_for_running_trials(study, heartbeat_interval(), log)
        if count_trials(study) >= limit:
            study.stop()

    study.optimize(Objective(args, base, log), n_trials=n_trials, callbacks=[callback], gc_after_trial=True)


def _worker_main(args: TuneArgs, worker: int, n_trials: Optional[int], messages: Any) -> None:
    """A worker process of ``--n-jobs``: runs its trials, reports them on ``messages``."""
    try:
        if "OMP_NUM_THREADS" not in os.environ:
            import torch

            torch.set_num_threads(max(1, (os.cpu_count() or 1) // max(1, args.n_jobs)))
        _quiet_optuna(args.verbose)
        base = Base.load(args)
        study = open_study(args, base, worker)

        def on_trial(trial: Any) -> None:
            messages.put(("trial", describe_trial(trial), trial.state.name, trial.value))

        run_trials(args, base, study, n_trials, on_trial, lambda line: messages.put(("log", line, None, None)))
    except BaseException as error:  # the parent reports it
        detail = "".join(traceback.format_exception_only(type(error), error)).strip()
        if not isinstance(error, ConfigError):
            detail = traceback.format_exc()
        messages.put(("error", f"worker {worker}: {detail}", None, None))
        raise SystemExit(1) from None
    finally:
        messages.put(("done", str(worker), None, None))


def split_trials(n_trials: Optional[int], n_jobs: int) -> List[Optional[int]]:
    """Trials per worker: ``n_trials`` spread evenly (``None`` stays ``None`` for each)."""
    if n_trials is None:
        return [None] * n_jobs
    return [n_trials // n_jobs + (1 if i < n_trials % n_jobs else 0) for i in range(n_jobs)]


def _quiet_optuna(verbose: int) -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.INFO if verbose >= 2 else optuna.logging.WARNING)


class _Progress:
    """A tqdm bar over trials, with the best value; log lines are written above it."""

    def __init__(self, total: Optional[int], verbose: int) -> None:
        self.verbose = verbose
        self.bar: Any = None
        self.best: Optional[float] = None
        if verbose >= 1 and total != 0:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc="trials", unit="trial", dynamic_ncols=True, file=sys.stderr)

    def log(self, line: str) -> None:
        if self.verbose < 1:
            return
        message = f"[sb3_blocks.tune] {line}"
        if self.bar is not None:
            self.bar.write(message, file=sys.stdout)
        else:
            print(message, flush=True)

    def trial(self, line: str, state: str, value: Optional[float]) -> None:
        if state == "COMPLETE" and value is not None and (self.best is None or value > self.best):
            self.best = value
        self.log(line)
        if self.bar is not None:
            self.bar.update(1)
            if self.best is not None:
                self.bar.set_postfix(best=f"{self.best:.3f}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _run_workers(args: TuneArgs, counts: List[Optional[int]], progress: _Progress) -> None:
    context = multiprocessing.get_context("spawn")
    messages = context.Queue()
    workers = [
        context.Process(target=_worker_main, args=(args, i, count, messages), name=f"sb3_blocks.tune worker {i}")
        for i, count in enumerate(counts)
    ]
    for worker in workers:
        worker.start()
    errors: List[str] = []
    done = 0
    try:
        while done < len(workers):
            try:
                kind, text, state, value = messages.get(timeout=1.0)
            except queue_module.Empty:
                if not any(w.is_alive() for w in workers):
                    break  # a worker died before it could say so
                continue
            if kind == "trial":
                progress.trial(text, state, value)
            elif kind == "log":
                progress.log(text)
            elif kind == "error":
                errors.append(text)
                progress.log(f"error in {text}")
            elif kind == "done":
                done += 1
    except KeyboardInterrupt:
        for worker in workers:
            worker.terminate()
        raise
    finally:
        for worker in workers:
            worker.join()
    failed = [f"worker {i} exited with code {w.exitcode}" for i, w in enumerate(workers) if w.exitcode != 0]
    if errors or failed:
        raise TuneError("; ".join(errors or failed).strip())


# --------------------------------------------------------------------- exports
def to_expression(value: Any) -> str:
    """A Python expression for ``value`` that :func:`~sb3_blocks.training.config.evaluate_string`
    reads back (``dict(net_arch=[64], activation_fn=nn.ReLU)``); classes it cannot name
    become dotted-path strings, which the config loader resolves at the top of ``policy_kwargs``.

    :param value: a dict, list, tuple, class or plain value
    :raises TypeError: for an object with no expression (e.g. an instance)
    """
    if isinstance(value, dict):
        if all(isinstance(k, str) and k.isidentifier() for k in value):
            return "dict(" + ", ".join(f"{k}={to_expression(v)}" for k, v in value.items()) + ")"
        return "{" + ", ".join(f"{k!r}: {to_expression(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(to_expression(v) for v in value) + "]"
    if isinstance(value, tuple):
        return "(" + "".join(f"{to_expression(v)}, " for v in value) + ")"
    if isinstance(value, type):
        name = value.__name__
        for candidate in (f"nn.{name}", f"torch.optim.{name}", f"torch.{name}", name):
            try:
                if evaluate_string(candidate) is value:
                    return candidate
            except Exception:  # an attribute the namespace lacks
                continue
        return repr(f"{value.__module__}.{value.__qualname__}")
    if value is None or isinstance(value, (bool, int, float, str)):
        return repr(value)
    raise TypeError(f"cannot write {type(value).__name__} {value!r} as a hyperparameter expression")


def best_entry(base: Base, params: Mapping[str, Any]) -> Dict[str, Any]:
    """The base entry with a trial's parameters, as plain YAML values (``policy_kwargs`` and
    ``replay_buffer_kwargs`` as ``dict(...)`` strings, classes as dotted paths).

    :param base: the base configuration
    :param params: the trial's parameters
    """
    merged = samplers.apply(params, base.resolved)
    changed = set(samplers.changed_keys(params))
    out: Dict[str, Any] = {}
    for key in list(base.raw) + [k for k in merged if k not in base.raw]:
        value = merged[key] if key in changed else base.raw[key]
        if key in ("policy_kwargs", "replay_buffer_kwargs") and isinstance(value, dict):
            try:
                value = to_expression(value)
            except TypeError:
                value = plain(value)
        elif key == "n_timesteps":
            value = int(float(value))
        else:
            value = plain(value)
        out[key] = value
    return out


def write_best(study: Any, base: Base, args: TuneArgs, path: Path) -> Optional[Path]:
    """Write the best complete trial as an entry keyed by env id; ``None`` if there is none.

    :param study: the study
    :param base: the base configuration
    :param args: the sweep's arguments
    :param path: the YAML file
    """
    from optuna.trial import TrialState

    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        return None
    best = study.best_trial
    entry = best_entry(base, best.params)
    header = [
        f"# Best trial of study {study.study_name!r}: trial {best.number}, objective {best.value:.4f}",
        f"# ({args.n_timesteps or base.n_timesteps} env steps per trial, {args.n_evaluations} evaluations of "
        f"{args.eval_episodes} episodes; base config {base.conf_file}).",
        f"# Sampled: {json.dumps(best.params, sort_keys=True)}",
        f"# Train with: python -m sb3_blocks.train --algo {args.algo} -conf {path} "
        + (f"--env {base.target}" if args.env else f"--curriculum {args.curriculum}"),
    ]
    tmp = path.with_suffix(".tmp")
    tmp.write_text("\n".join(header) + "\n" + yaml.safe_dump({base.target: entry}, sort_keys=False, width=10_000))
    os.replace(tmp, path)
    return path


def write_trials_csv(study: Any, path: Path) -> Path:
    """One row per trial: number, state, value, times, parameters, pruning reason, the failed
    trial it reruns (``retry_of``, see :func:`open_storage`), host and run folder, intermediate
    values (JSON).

    :param study: the study
    :param path: the CSV file
    """
    trials = study.get_trials(deepcopy=False)
    param_names = sorted({name for t in trials for name in t.params})
    fields = ["number", "state", "value", "datetime_start", "datetime_complete", "duration_s"]
    fields += [f"params_{n}" for n in param_names]
    fields += ["pruned_reason", "retry_of", "host", "run_dir", "intermediate_values"]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields)
        writer.writeheader()
        for t in trials:
            duration = (t.datetime_complete - t.datetime_start).total_seconds() if t.datetime_complete else None
            row: Dict[str, Any] = {
                "number": t.number,
                "state": t.state.name,
                "value": "" if t.value is None else t.value,
                "datetime_start": t.datetime_start.isoformat() if t.datetime_start else "",
                "datetime_complete": t.datetime_complete.isoformat() if t.datetime_complete else "",
                "duration_s": "" if duration is None else round(duration, 3),
                "pruned_reason": t.user_attrs.get("pruned_reason", ""),
                "retry_of": t.system_attrs.get("failed_trial", ""),
                "host": t.user_attrs.get("host", ""),
                "run_dir": t.user_attrs.get("run_dir", ""),
                "intermediate_values": json.dumps({str(k): v for k, v in sorted(t.intermediate_values.items())}),
            }
            row.update({f"params_{n}": t.params.get(n, "") for n in param_names})
            writer.writerow(row)
    os.replace(tmp, path)
    return path


def importance_evaluator() -> Tuple[Any, str]:
    """fANOVA where scikit-learn is installed, else PED-ANOVA (numpy only)."""
    import optuna

    try:
        import sklearn  # noqa: F401

        return optuna.importance.FanovaImportanceEvaluator(seed=0), "fanova"
    except ImportError:
        return optuna.importance.PedAnovaImportanceEvaluator(), "ped-anova"


def write_importance(study: Any, path: Path) -> Tuple[Optional[Path], str]:
    """Parameter importances as JSON; ``(None, why not)`` when they cannot be computed.

    :param study: the study
    :param path: the JSON file
    """
    import optuna
    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(complete) < 2:
        return None, f"{len(complete)} complete trial(s), importances need 2"
    evaluator, name = importance_evaluator()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            importances = optuna.importance.get_param_importances(study, evaluator=evaluator)
    except Exception as error:
        return None, f"{name} importance failed: {type(error).__name__}: {error}"
    path.write_text(json.dumps({"evaluator": name, "importances": importances}, indent=2) + "\n")
    return path, name


def write_plots(study: Any, folder: Path) -> Tuple[List[Path], List[str]]:
    """``history.png`` and ``importance.png`` with Optuna's matplotlib plots.

    :param study: the study
    :param folder: where the images go
    :return: the files written and, for each one not written, why
    """
    from optuna.trial import TrialState

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from optuna.visualization import matplotlib as optuna_plots
    except ImportError:
        return [], ["plots skipped: matplotlib is not installed (pip install matplotlib)"]
    written: List[Path] = []
    skipped: List[str] = []
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    jobs: List[Tuple[str, Callable[[], Any]]] = [("history.png", lambda: optuna_plots.plot_optimization_history(study))]
    if len(complete) >= 2:
        evaluator, _ = importance_evaluator()
        jobs.append(("importance.png", lambda: optuna_plots.plot_param_importances(study, evaluator=evaluator)))
    else:
        skipped.append("importance.png skipped: importances need 2 complete trials")
    for filename, plot in jobs:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                axes = plot()
            figure = axes.figure if hasattr(axes, "figure") else axes[0].figure
            figure.tight_layout()
            figure.savefig(folder / filename, dpi=120)
            plt.close(figure)
            written.append(folder / filename)
        except Exception as error:
            skipped.append(f"{filename} skipped: {type(error).__name__}: {error}")
    return written, skipped


def export(study: Any, base: Base, args: TuneArgs, log: Log) -> Dict[str, Path]:
    """Write the best entry, the trials CSV, the importances and the plots into the study folder.

    :param study: the study
    :param base: the base configuration
    :param args: the sweep's arguments
    :param log: where lines go
    :return: name -> file written (``best``, ``trials``, ``importance``, ``history.png``, ...)
    """
    folder = study_dir(args, base)
    folder.mkdir(parents=True, exist_ok=True)
    out: Dict[str, Path] = {"trials": write_trials_csv(study, folder / TRIALS_FILE)}
    best = write_best(study, base, args, folder / BEST_FILE)
    if best is None:
        log("no complete trial yet: no best hyperparameters written")
    else:
        out["best"] = best
        trial = study.best_trial
        log(f"best trial {trial.number}: {trial.value:.3f} -> {best}")
    importance, how = write_importance(study, folder / "importance.json")
    if importance is None:
        log(f"importances skipped: {how}")
    else:
        out["importance"] = importance
    plots, skipped = write_plots(study, folder)
    out.update({p.name: p for p in plots})
    for line in skipped:
        log(line)
    return out


# ------------------------------------------------------------------ the sweep
def tune(args: TuneArgs) -> Path:
    """Run a sweep (or, with ``n_trials=0``, only write its exports); returns the study folder.

    With ``max_total_trials``, the trials run here are those left of it when the sweep begins
    (at most ``n_trials``); with a database storage, ``n_trials`` (or no count) bounds them
    instead and :func:`run_trials` stops at the limit, so that a trial running elsewhere whose
    worker dies can be run again here (see :func:`open_storage`).

    :param args: the sweep's arguments
    :raises ConfigError: for bad arguments, files or storage
    :raises TuneError: if a worker process failed
    """
    check_args(args)
    if args.n_trials is None and args.max_total_trials is None:
        args = dataclasses.replace(args, n_trials=20)
    _quiet_optuna(args.verbose)
    base = Base.load(args)
    folder = study_dir(args, base)
    study = open_study(args, base)  # created here first, so that workers only load it
    existing = count_trials(study)
    total = args.n_trials
    if args.max_total_trials is not None:
        left = max(0, args.max_total_trials - existing)
        total = left if total is None else min(total, left)
    progress = _Progress(total, args.verbose)
    progress.log(
        f"study {study_name(args, base)!r} in {describe_storage(args.storage, folder)}: {existing} trial(s) so far; "
        f"{base.n_timesteps} env steps per trial, an evaluation every {base.eval_freq}"
    )
    try:
        if total != 0:
            # total None: until max_total_trials, however many that takes here
            n_jobs = args.n_jobs if total is None else min(args.n_jobs, total)
            # total counts other workers' running trials, which may fail and be queued again
            runs = args.n_trials if uses_heartbeat(args.storage) and args.max_total_trials is not None else total
            if n_jobs == 1:
                run_trials(
                    args,
                    base,
                    study,
                    runs,
                    lambda trial: progress.trial(describe_trial(trial), trial.state.name, trial.value),
                    progress.log,
                )
            else:
                _run_workers(args, split_trials(runs, n_jobs), progress)
    except (KeyboardInterrupt, TuneError):
        progress.close()
        export(study, base, args, progress.log)  # what the finished trials say so far
        raise
    finally:
        progress.close()
    export(study, base, args, progress.log)
    return folder
