"""Hyperparameter sweeps with Optuna (``python -m sb3_blocks.tune``).

* :mod:`sb3_blocks.tuning.samplers`: trial -> hyperparameters of the graph SAC, merged into
  the configured entry (a custom features extractor survives);
* :mod:`sb3_blocks.tuning.study`: storage (journal file or database URL), sampler, pruner,
  the objective (success rate), worker processes and the exports (best entry, trials CSV,
  importances, plots).

Optuna is an optional dependency (``pip install -e ".[zoo]"``); this package imports it only
when a sweep runs.
"""

from sb3_blocks.tuning.samplers import DEFAULT_SPACE, FloatRange, SearchSpace, apply, sample
from sb3_blocks.tuning.study import Base, Objective, TuneArgs, TuneError, export, open_storage, open_study, tune

__all__ = [
    "DEFAULT_SPACE",
    "Base",
    "FloatRange",
    "Objective",
    "SearchSpace",
    "TuneArgs",
    "TuneError",
    "apply",
    "export",
    "open_storage",
    "open_study",
    "sample",
    "tune",
]
