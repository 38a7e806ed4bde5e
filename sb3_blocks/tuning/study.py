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

import dataclasses
from pathlib import Path

from sb3_blocks.tuning.config import Base, TuneArgs, TuneError, check_args, open_study, study_dir, study_name
from sb3_blocks.tuning.export import export
from sb3_blocks.tuning.storage import describe_storage, uses_heartbeat
from sb3_blocks.tuning.workers import (
    _Progress,
    _quiet_optuna,
    _run_workers,
    count_trials,
    describe_trial,
    run_trials,
    split_trials,
)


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
