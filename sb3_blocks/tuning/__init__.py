"""Hyperparameter sweeps with Optuna (``python -m sb3_blocks.tune``).

* :mod:`sb3_blocks.tuning.samplers`: trial -> hyperparameters of the graph SAC, merged into
  the configured entry (a custom features extractor survives);
* :mod:`sb3_blocks.tuning.config`: the sweep's arguments, base entry, sampler, pruner, study;
* :mod:`sb3_blocks.tuning.storage`: journal file or database URL, heartbeats, reruns;
* :mod:`sb3_blocks.tuning.objective`: a trial's objective (success rate) and divergence;
* :mod:`sb3_blocks.tuning.workers`: trials in this process or in worker processes;
* :mod:`sb3_blocks.tuning.export`: best entry, trials CSV, importances, plots;
* :mod:`sb3_blocks.tuning.study`: :func:`tune`, the sweep (what ``python -m sb3_blocks.tune`` runs).

Optuna is an optional dependency (``pip install -e ".[zoo]"``); this package imports it only
when a sweep runs.
"""

from sb3_blocks.tuning.config import Base, TuneArgs, TuneError, open_study
from sb3_blocks.tuning.export import export
from sb3_blocks.tuning.objective import Objective
from sb3_blocks.tuning.samplers import DEFAULT_SPACE, FloatRange, SearchSpace, apply, sample
from sb3_blocks.tuning.storage import open_storage
from sb3_blocks.tuning.study import tune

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
