"""What a study leaves in its folder: the best entry (``best_hyperparams.yml``), every
trial (``trials.csv``), parameter importances and Optuna's plots."""

from __future__ import annotations

import json
import os
import uuid
import warnings
from datetime import timedelta
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import yaml

from sb3_blocks.training.config import (
    evaluate_string,
    plain,
)
from sb3_blocks.tuning import samplers
from sb3_blocks.tuning.config import Base, Log, TuneArgs, study_dir

BEST_FILE = "best_hyperparams.yml"
TRIALS_FILE = "trials.csv"


# --------------------------------------------------------------------- exports
def replace_atomically(path: Path, write: Callable[[Path], Any]) -> Path:
    """Have ``write`` fill a temporary file of this process beside ``path``, then rename it
    over ``path``: a reader sees the old file or the new one, and independent tune processes
    exporting into one study folder at once do not take each other's temporary file.

    :param path: the file to write
    :param write: writes the whole file to the path it is given (its return value is unused)
    :return: ``path``
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")  # the umask's mode, not 0600
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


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
    text = "\n".join(header) + "\n" + yaml.safe_dump({base.target: entry}, sort_keys=False, width=10_000)
    return replace_atomically(path, lambda tmp: tmp.write_text(text))


#: trials.csv's names for the columns of Optuna's ``trials_dataframe`` that are ours.
_TRIAL_COLUMNS = {
    "duration": "duration_s",
    "user_attrs_pruned_reason": "pruned_reason",
    "system_attrs_failed_trial": "retry_of",  # set by Optuna's RetryFailedTrialCallback
    "user_attrs_host": "host",
    "user_attrs_run_dir": "run_dir",
}


def write_trials_csv(study: Any, path: Path) -> Path:
    """Optuna's ``trials_dataframe`` as CSV, one row per trial: number, state, value, times,
    duration in seconds, ``params_*``, the pruning reason, the failed trial it reruns
    (``retry_of``, see :func:`open_storage`), host, run folder, the other user and system
    attributes, and the intermediate values (``intermediate_values_<evaluation>``).

    :param study: the study
    :param path: the CSV file (written atomically)
    """
    attrs: Tuple[str, ...] = ("number", "state", "value", "datetime_start", "datetime_complete", "duration")
    attrs += ("params", "user_attrs", "system_attrs", "intermediate_values")
    frame = study.trials_dataframe(attrs=attrs)
    for column in _TRIAL_COLUMNS:
        if column not in frame.columns:
            frame[column] = None
    frame = frame.rename(columns=_TRIAL_COLUMNS)
    frame["duration_s"] = frame["duration_s"].map(lambda d: d.total_seconds() if isinstance(d, timedelta) else None)
    # nullable dtypes: an integer parameter that some trials lack stays "16", not "16.0"
    return replace_atomically(path, lambda tmp: frame.convert_dtypes().to_csv(tmp, index=False))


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
    :param path: the JSON file (written atomically)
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
    text = json.dumps({"evaluator": name, "importances": importances}, indent=2) + "\n"
    return replace_atomically(path, lambda tmp: tmp.write_text(text)), name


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
