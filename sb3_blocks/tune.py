"""Tune hyperparameters with Optuna: ``python -m sb3_blocks.tune (--env ID | --curriculum FILE) ...``.

Flags follow rl-zoo3's ``-optimize`` mode.  Each trial trains ``-n`` env steps with sampled
hyperparameters merged into the ``-conf`` entry, is evaluated ``--n-evaluations`` times
(``--eval-episodes`` episodes each) and scores the last success rate.  The study goes to
LOG_FOLDER/STUDY_NAME/ (journal, trial runs, best_hyperparams.yml, trials.csv, plots).
Examples::

    python -m sb3_blocks.tune -n 20000 --n-trials 30 --n-jobs 2 \\
      --env FetchBlockConstruction_1Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    # several machines, one study (the same command on each, its own --seed):
    python -m sb3_blocks.tune -n 20000 --max-total-trials 100 --seed 1 \\
      --storage postgresql://optuna:secret@db-host/optuna --env ...
    python -m sb3_blocks.tune --n-trials 0 --env ...     # only write the exports again
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

os.environ.setdefault("MUJOCO_GL", "egl")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sb3_blocks.tune", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--env", default=None, help="env id to tune on (or --curriculum)")
    p.add_argument("--algo", default="sac", help="sac (default), td3, or tqc (needs sb3-contrib)")
    p.add_argument(
        "-n", "--n-timesteps", type=int, default=None, help="env steps per trial (default: the config's n_timesteps)"
    )
    p.add_argument(
        "--n-trials",
        type=int,
        default=None,
        help="trials this command runs, over its --n-jobs workers (default: 20, or until --max-total-trials); "
        "0: only write the exports",
    )
    p.add_argument(
        "--max-total-trials",
        type=int,
        default=None,
        help="stop when the study holds this many trials, from every worker and machine (default: no limit)",
    )
    p.add_argument("--n-jobs", type=int, default=1, help="worker processes on this machine (default: 1)")
    p.add_argument("--sampler", choices=("tpe", "random"), default="tpe", help="tpe (multivariate, default) or random")
    p.add_argument(
        "--pruner", choices=("median", "halving", "none"), default="median", help="median (default), halving or none"
    )
    p.add_argument(
        "--n-startup-trials", type=int, default=5, help="random trials before TPE and median pruning (default: 5)"
    )
    p.add_argument(
        "--n-evaluations", type=int, default=5, help="evaluations per trial, reported for pruning (default: 5)"
    )
    p.add_argument("--eval-episodes", type=int, default=10, help="deterministic episodes per evaluation (default: 10)")
    p.add_argument(
        "--storage",
        default=None,
        help="journal file or database URL, e.g. postgresql://user:pw@host/db "
        "(default: LOG_FOLDER/STUDY_NAME/study.journal)",
    )
    p.add_argument("--study-name", default=None, help="default: ALGO_<env id or curriculum name>")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the trials' training and, with the worker index, of the sampler (default: 0)",
    )
    p.add_argument(
        "-f", "--log-folder", default="logs/tune", help="studies go to LOG_FOLDER/STUDY_NAME (default: logs/tune)"
    )
    p.add_argument(
        "-conf",
        "--conf-file",
        default=None,
        help="base hyperparameter file, YAML or Python (default: hyperparams/ALGO.yml)",
    )
    p.add_argument("--curriculum", default=None, help="tune over a curriculum file (objective: stage + success rate)")
    p.add_argument(
        "-params",
        "--hyperparams",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="fixed overrides of the base entry, e.g. buffer_size:100000",
    )
    p.add_argument(
        "--network",
        default=None,
        help="relational core to tune (gatv2, deepset, mhsa, graph_network, mlp; default: the base entry's); "
        "only the graph settings it takes are sampled",
    )
    p.add_argument(
        "--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE", help="training env constructor arguments"
    )
    p.add_argument(
        "--space", default=None, help="search-space YAML changing the default ranges (see sb3_blocks.tuning.samplers)"
    )
    p.add_argument("--device", default="auto", help="auto, cpu or cuda (default: auto)")
    p.add_argument(
        "--verbose",
        type=int,
        default=1,
        help="0 quiet, 1 progress bar and a line per trial (default), 2 training lines",
    )
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    try:
        import optuna  # noqa: F401
    except ImportError:
        print('error: python -m sb3_blocks.tune needs optuna: pip install -e ".[zoo]"', file=sys.stderr)
        return 2
    from sb3_blocks.training import ConfigError
    from sb3_blocks.training.config import parse_overrides
    from sb3_blocks.tuning import TuneArgs, TuneError, tune

    try:
        # Every flag's destination is a TuneArgs field of the same name.
        values = vars(args)
        values["hyperparams"] = parse_overrides(args.hyperparams)
        values["env_kwargs"] = parse_overrides(args.env_kwargs, "env kwarg")
        tune(TuneArgs(**values))
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except TuneError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except (ValueError, TypeError) as error:
        print(f"error: {type(error).__name__}: {str(error).splitlines()[0] if str(error) else error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: the study keeps its finished trials; run the same command to continue", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
