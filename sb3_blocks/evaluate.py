"""Evaluate a model: ``python -m sb3_blocks.evaluate --model RUN_OR_ZIP (--env ID ... | --suite NAME)``.

Writes ``results.md`` (the layout of Table 1 of Azize 2021, with the paper's numbers for the
``table1`` suite), ``results.csv`` and ``results.json`` to ``--output``; the
``generalisation`` suite (single towers of 1 to 6 blocks, stack False and stack True) adds a
success-against-N table to ``results.md`` and draws ``generalisation.png``; with
``--save-video`` one mp4 per env, with ``--attention`` the actor's attention maps of one
episode per env (``attention_<env>.png`` and ``.npz``).  A graph policy runs on any number of
blocks: it is rebuilt for each env and takes the saved weights.  ``--model`` also takes the
name of a pretrained model (``first_stage``; see ``sb3_blocks.pretrained_models()``).  A line
is printed as each env finishes (the results files then hold every finished env), and a
status line every ``--progress-interval`` seconds while one runs.  Model zips are pickles,
and loading one runs the code it holds: evaluate only models you trust.  Examples::

    python -m sb3_blocks.evaluate --model logs/sac/paper_1 --suite table1 --seeds 0 1 2 --episodes 20
    python -m sb3_blocks.evaluate --model first_stage --suite generalisation --episodes 20
    python -m sb3_blocks.evaluate --model model.zip --save-video --attention \\
      --env FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Dict, List, Optional

os.environ.setdefault("MUJOCO_GL", "egl")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sb3_blocks.evaluate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--model",
        required=True,
        help="a model zip, a run folder (best_model.zip, else model.zip), or a pretrained model's name, e.g. "
        "first_stage (an existing path wins)",
    )
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument("--env", nargs="+", help="env ids to evaluate on")
    group.add_argument(
        "--suite",
        choices=["table1", "generalisation"],
        help="a named suite (table1: Table 1's columns of Azize 2021; generalisation: single towers of "
        "1 to 6 blocks, stack False and True, with a success-against-N table and generalisation.png)",
    )
    p.add_argument("--episodes", type=int, default=20, help="episodes per seed (default: 20)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="evaluation seeds (default: 0 1 2)")
    p.add_argument(
        "--deterministic",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="use the policy's mean action (default; --no-deterministic samples)",
    )
    p.add_argument("--save-video", action="store_true", help="write one mp4 per env")
    p.add_argument("--max-steps", type=int, default=None, help="cut episodes after this many steps (default: 50 N)")
    p.add_argument("--video-size", type=int, default=320, help="video width and height in pixels (default: 320)")
    p.add_argument("--attention", action="store_true", help="draw the actor's attention maps of one episode per env")
    p.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="constructor arguments of every evaluation env, e.g. p_start_in_gripper:1.0 (default: none)",
    )
    p.add_argument("--output", default="evaluation", help="output folder (default: evaluation)")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument(
        "--progress-interval",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="seconds between status lines while an env is evaluated (default: 30; 0: none)",
    )
    return p


def summary_line(row: Dict[str, Any], width: int = 0) -> str:
    """One env's result as a line: success mean +- std over seeds, mean return and length.

    :param row: a summary dict of :func:`sb3_blocks.evaluation.evaluate_suite`
    :param width: the label column's width
    """
    return (
        f"{row['label']:<{width}}  success {row['success_rate']:.2f} +- {row['success_std']:.2f}  "
        f"return {row['mean_return']:.1f}  length {row['mean_length']:.0f}"
    )


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    from sb3_blocks.envs import make_env
    from sb3_blocks.evaluation import SUITES, EvaluationError, evaluate_suite, load_model, policy_for
    from sb3_blocks.evaluation.media import attention_maps, plot_attention, plot_generalisation
    from sb3_blocks.evaluation.suite import curve_table
    from sb3_blocks.resources import model_argument
    from sb3_blocks.training.config import parse_overrides
    from sb3_blocks.training.progress import Heartbeat, format_duration

    if args.suite:
        envs = [(label, env_id) for label, env_id, _, _ in SUITES[args.suite]]
        published = {label: (mean, std) for label, _, mean, std in SUITES[args.suite]}
        paper = published if any(mean is not None for mean, _ in published.values()) else None
    else:
        envs = [(env_id, env_id) for env_id in args.env]
        paper = None
    width = max(len(label) for label, _ in envs)
    try:
        model_path = model_argument(args.model)  # a pretrained model's name -> its model.zip
        env_kwargs = parse_overrides(args.env_kwargs, "env kwarg")
        current = {"index": 1, "started": time.monotonic()}

        def running() -> str:
            index = int(current["index"])
            elapsed = format_duration(time.monotonic() - current["started"])
            if index > len(envs):  # every env is done; the heartbeat may beat once more
                return f"[{len(envs)}/{len(envs)}] writing the results ({elapsed})"
            return f"[{index}/{len(envs)}] {envs[index - 1][0]}: running for {elapsed}"

        def finished(row: Dict[str, Any]) -> None:
            elapsed = format_duration(time.monotonic() - current["started"])
            print(f"[{current['index']}/{len(envs)}] {summary_line(row, width)}  ({elapsed})", flush=True)
            current.update(index=int(current["index"]) + 1, started=time.monotonic())

        with Heartbeat(running, interval=args.progress_interval):
            rows = evaluate_suite(
                model_path,
                envs,
                episodes=args.episodes,
                seeds=args.seeds,
                deterministic=args.deterministic,
                save_video=args.save_video,
                output=args.output,
                device=args.device,
                paper=paper,
                video_size=args.video_size,
                max_steps=args.max_steps,
                env_kwargs=env_kwargs,
                on_row=finished,
            )
        if args.suite == "generalisation":
            plot_generalisation({args.model: rows}, os.path.join(args.output, "generalisation.png"))
            with open(os.path.join(args.output, "results.md"), "a") as file:
                file.write("\nSuccess against the number of blocks:\n\n" + curve_table(rows))
        if args.attention:
            import numpy as np

            model = load_model(model_path, args.device)
            for label, env_id in envs:
                env = make_env(env_id, **env_kwargs)
                maps = attention_maps(policy_for(model, env.observation_space), env, seed=args.seeds[0])
                name = "".join(c if c.isalnum() else "_" for c in label)
                np.savez(os.path.join(args.output, f"attention_{name}.npz"), attention=maps)
                plot_attention(maps, os.path.join(args.output, f"attention_{name}.png"), title=label)
    except (EvaluationError, ValueError, TypeError) as error:  # TypeError: an unknown env kwarg
        print(f"error: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    print(f"results: {os.path.join(args.output, 'results.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
