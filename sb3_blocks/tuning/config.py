"""A sweep's arguments, its base config entry, sampler, pruner and study (the objects every
other room of :mod:`sb3_blocks.tuning` shares)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any, Callable, Dict, Optional

from sb3_blocks.models.algorithms import algorithms
from sb3_blocks.training.config import (
    ConfigError,
    load_file,
    network_of,
    require_env_id,
    resolve,
    select_entry,
    with_network,
)
from sb3_blocks.tuning.samplers import SearchSpace
from sb3_blocks.tuning.storage import describe_storage, open_storage

SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "halving", "none")
#: Study attributes that must match when a study is resumed.
STUDY_KEYS = ("algo", "target", "network", "n_timesteps", "n_evaluations", "space")

#: Where a sweep writes its log lines (stdout, or a worker's message queue).
Log = Callable[[str], None]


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

        algos = algorithms()
        if args.algo not in algos:
            raise ConfigError(f"unknown algo {args.algo!r}; valid: {', '.join(sorted(algos))}")
        if bool(args.env) == bool(args.curriculum):
            raise ConfigError("give exactly one of --env and --curriculum")
        if args.env:
            require_env_id(args.env)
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
