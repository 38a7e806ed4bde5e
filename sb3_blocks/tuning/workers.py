"""Running trials: in this process or in worker processes, with a progress line, counting
the trials of every worker and machine."""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_module
import sys
import time
import traceback
import warnings
from typing import Any, Callable, List, Optional

from sb3_blocks.training.config import (
    ConfigError,
)
from sb3_blocks.tuning.config import Base, Log, TuneArgs, TuneError, open_study
from sb3_blocks.tuning.objective import Objective
from sb3_blocks.tuning.storage import heartbeat_interval, uses_heartbeat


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
