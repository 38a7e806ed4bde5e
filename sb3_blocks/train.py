"""Train an agent: ``python -m sb3_blocks.train [--env ID | --curriculum FILE] ...``.

Without ``--env`` or ``--curriculum`` it runs the curriculum of Azize 2021 (section 6.3)
(``hyperparams/curriculum/paper.yml``).  Flags follow rl-zoo3's names.  Examples::

    python -m sb3_blocks.train -n 20000                       # the paper curriculum, 20k steps
    python -m sb3_blocks.train --eval-freq 5000 -params batch_size:512 learning_rate:5e-4 \\
      --env FetchBlockConstruction_1Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    python -m sb3_blocks.train --resume logs/sac/paper_1 -n 100000   # 100k more steps
    python -m sb3_blocks.train -i first_stage --start-stage 1   # on from stage 2, the pretrained model

Config files are found in this order: the path given with ``-conf`` / ``--curriculum``, the
checkout's top-level ``hyperparams/``, then the copy installed with the package.  At the
default ``--verbose 1`` a status line (steps, steps/s, episodes, rolling training success,
stage, ETA) is printed every ``--progress-interval`` seconds.  Ctrl-C (SIGINT) or SIGTERM
(``kill PID``) ends a run with a checkpoint and ``model.zip`` at the step it reached (exit code
130 or 143).  Model zips, replay buffers and
checkpoints are pickles, and hyperparameter files are evaluated as Python: use only files
you trust.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

os.environ.setdefault("MUJOCO_GL", "egl")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sb3_blocks.train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--algo", default=None, help="sac (default), td3, or tqc (needs sb3-contrib)")
    p.add_argument("--env", default=None, help="env id to train on, without a curriculum")
    p.add_argument(
        "-n",
        "--n-timesteps",
        type=int,
        default=None,
        help="env steps to train (default: the config's n_timesteps); with --resume: steps beyond the checkpoint",
    )
    p.add_argument("-f", "--log-folder", default="logs", help="runs go to LOG_FOLDER/ALGO/<name>_<k> (default: logs)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--device", default="auto", help="auto, cpu or cuda (default: auto)")
    p.add_argument(
        "-conf",
        "--conf-file",
        default=None,
        help="hyperparameter file, YAML or Python (default: hyperparams/ALGO.yml of the checkout, else the "
        "installed copy)",
    )
    p.add_argument(
        "-params",
        "--hyperparams",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help='override config entries, e.g. learning_rate:3e-4 policy_kwargs:"dict(net_arch=[64])" (a '
        "curriculum stage's own hyperparams still win during that stage: see --stage-params)",
    )
    p.add_argument(
        "--stage-params",
        dest="stage_hyperparams",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="replace every curriculum stage's train_freq, gradient_steps, batch_size, learning_rate or gamma, "
        "e.g. learning_rate:1e-4 (a new run records them in its config.yml; on --resume they apply from there "
        "on and later resumes keep them)",
    )
    p.add_argument(
        "--network",
        default=None,
        help="relational core of the graph policy's actor and critics: gatv2 (the config's default), deepset, "
        "mhsa, graph_network or mlp (the config's other policy_kwargs are kept)",
    )
    p.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="training env constructor arguments, e.g. p_start_in_gripper:0.5 max_blocks:4",
    )
    p.add_argument("--n-envs", type=int, default=None, help="parallel training envs (SubprocVecEnv above 1)")
    p.add_argument("--eval-freq", type=int, default=None, help="env steps between evaluations (default: curriculum's)")
    p.add_argument("--eval-episodes", type=int, default=None, help="episodes per evaluation (default: curriculum's)")
    p.add_argument(
        "--confirm-episodes",
        type=int,
        default=None,
        help="more episodes after an evaluation that reaches the threshold; the stage passes only if all of "
        "them together reach it (0: none; default: curriculum's confirm_episodes)",
    )
    p.add_argument(
        "--save-freq",
        type=int,
        default=50_000,
        help="env steps between checkpoints, 0 for stage ends and the end only (default: 50000)",
    )
    p.add_argument("--keep-checkpoints", type=int, default=2, help="checkpoints kept (default: 2)")
    p.add_argument("-tb", "--tensorboard-log", default=None, help="tensorboard folder (default: the run's logs/)")
    p.add_argument("--progress", action="store_true", help="show SB3's progress bar")
    p.add_argument(
        "--progress-interval",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="seconds between status lines at --verbose 1 (default: 30; 0: every step)",
    )
    p.add_argument(
        "--curriculum",
        default=None,
        help="curriculum YAML file (default: hyperparams/curriculum/paper.yml of the checkout, else the "
        "installed copy)",
    )
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a run from its latest checkpoint")
    p.add_argument(
        "-i",
        "--trained-agent",
        default=None,
        metavar="MODEL_ZIP_OR_NAME",
        help="start a new run from a saved model (weights, optimizers, alpha; not its replay buffer "
        "nor its step count): a model zip, e.g. RUN_DIR/model.zip, or a pretrained model's name, e.g. "
        "first_stage (an existing path wins)",
    )
    p.add_argument(
        "--replay-buffer",
        default=None,
        metavar="PATH",
        help="start a new run with this replay buffer: a replay_buffer.pkl, a checkpoint folder or a run "
        "folder (its latest checkpoint); its spaces must be the first stage's, and HER relabels it with "
        "this run's reward",
    )
    p.add_argument(
        "--distill-steps",
        type=int,
        default=0,
        metavar="K",
        help="with -i and --replay-buffer: distil the -i model's actor and critics into this run's networks "
        "(e.g. another graph-network width) for K steps on the buffer, save RUN_DIR/distilled_model.zip, "
        "then train (default 0: load the weights instead)",
    )
    p.add_argument(
        "--distill-lr",
        type=float,
        default=1e-3,
        help="Adam's initial step size for --distill-steps, decayed linearly to a tenth (default 1e-3)",
    )
    p.add_argument(
        "--start-stage",
        type=int,
        default=0,
        help="curriculum stage to begin with (0-based; default 0), e.g. 1 to go on from a trained first stage",
    )
    p.add_argument("--save-video", action="store_true", help="write an mp4 per finished stage to RUN_DIR/videos")
    p.add_argument(
        "--ema-horizon",
        type=float,
        default=None,
        metavar="STEPS",
        help="evaluate an exponential moving average of the policy's weights over ~STEPS env steps "
        "(restarted at each stage) instead of the weights themselves; stage models, best_model.zip "
        "and ema_model.zip hold it (default: the curriculum's ema_horizon, else off)",
    )
    p.add_argument(
        "--population",
        nargs="+",
        default=[],
        metavar="RUN_DIR",
        help="the folders of runs trained side by side with this one (each started with the others'): every "
        "--population-every steps this run pulls its weights toward the mean of its own and their newest "
        "checkpoints' (kept on --resume)",
    )
    p.add_argument(
        "--population-every",
        type=int,
        default=10_000,
        metavar="STEPS",
        help="env steps between pulls, a multiple of --save-freq (default: 10000)",
    )
    p.add_argument(
        "--population-weight",
        type=float,
        default=0.5,
        metavar="W",
        help="the share of the way to the population's mean each pull goes, in (0, 1] (default: 0.5)",
    )
    p.add_argument(
        "--population-wait",
        type=float,
        default=600.0,
        metavar="SECONDS",
        help="how long a pull waits for the other runs to reach its step (default: 600)",
    )
    p.add_argument(
        "--verbose", type=int, default=1, help="0 quiet, 1 progress and status lines (default), 2 also SB3's output"
    )
    p.add_argument(
        "--num-threads",
        type=int,
        default=1,
        help="torch threads (default: 1; -1 for torch's default). Our small networks gain little from "
        "more, and on a 2-core machine a multi-threaded run beside any other busy process is many "
        "times slower",
    )
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    from sb3_blocks.training import CheckpointError, ConfigError, TrainArgs, make_trainer
    from sb3_blocks.training.config import parse_overrides

    try:
        # Every flag's destination is a TrainArgs field of the same name.
        values = vars(args)
        threads = values.pop("num_threads")
        if threads > 0:
            import torch

            torch.set_num_threads(threads)
        values["hyperparams"] = parse_overrides(args.hyperparams)
        values["stage_hyperparams"] = parse_overrides(args.stage_hyperparams, "stage hyperparameter")
        values["env_kwargs"] = parse_overrides(args.env_kwargs, "env kwarg")
        train_args = TrainArgs(**values)
        trainer = make_trainer(train_args)
        trainer.run()
        if trainer.interrupted_by is not None:
            # the shell's code for a run ended by that signal (130 SIGINT, 143 SIGTERM); its checkpoint is complete
            return 128 + int(trainer.interrupted_by)
    except (ConfigError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except (ValueError, TypeError) as error:
        # e.g. an env or algorithm argument of the wrong type or value
        print(f"error: {type(error).__name__}: {str(error).splitlines()[0] if str(error) else error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
