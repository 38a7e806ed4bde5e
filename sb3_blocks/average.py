"""Average the weights of saved models into one: ``python -m sb3_blocks.average``.

The mean of the policies of a run's last checkpoints, or of the model zips given (see
:mod:`sb3_blocks.training.averaging`), saved as a model zip that ``evaluate --model`` and
``train -i`` take.  With ``--greedy ENV_ID`` it is a greedy soup instead: the models are
scored on ``--episodes`` fresh episodes of that env (reset seeds ``--seed``, ``--seed + 1``,
...; deterministic actions), ranked (or taken in the order given, ``--keep-order``), and each
joins the soup only when the soup's success with it is at least its success without it
(``--start K``: the first K models given start the soup, to extend a soup built before); every
decision is printed, and written with the scores to ``OUTPUT.json`` beside the soup.  Nothing
is overwritten.  Model zips are pickles: average only models you trust.  Examples::

    python -m sb3_blocks.average --run logs/sac/paper_1 --last 3 --output averaged.zip
    python -m sb3_blocks.average --models a/model.zip b/model.zip --output averaged.zip
    E3=FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    python -m sb3_blocks.average --models a.zip b.zip c.zip --output soup.zip \\
        --greedy $E3 --env-kwargs max_blocks:3 --episodes 300 --seed 4000

A greedy soup costs one score per model tried alone (none with ``--keep-order``), one for its
start and one per model tried after it: with 300 episodes of 3 blocks, ~4 minutes each on one
core.  Held-out means held out: report the soup on episodes it was not chosen on.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import List, Optional


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sb3_blocks.average", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--run", help="a run folder (with checkpoints/): average its newest complete checkpoints")
    source.add_argument("--models", nargs="+", help="two or more model zips (or run folders) to average")
    p.add_argument("--last", type=int, default=3, help="with --run: how many checkpoints (default 3)")
    p.add_argument("--output", required=True, help="the averaged model zip to write (must not exist)")
    p.add_argument("--device", default="cpu", help="torch device to load the models on (default cpu)")
    greedy = p.add_argument_group("greedy soup")
    greedy.add_argument("--greedy", metavar="ENV_ID", help="build a greedy soup scored on this env")
    greedy.add_argument("--episodes", type=int, default=100, help="episodes per score (default 100)")
    greedy.add_argument("--seed", type=int, default=0, help="the first reset seed of the scored episodes (default 0)")
    greedy.add_argument("--env-kwargs", nargs="*", default=[], help="the scored env's arguments, key:value")
    greedy.add_argument(
        "--keep-order", action="store_true", help="try the models in the order given, without scoring each alone"
    )
    greedy.add_argument(
        "--start",
        type=int,
        default=0,
        help="the first START models given start the soup together, never left out (a soup to extend; default 0: "
        "the best-ranked model starts it)",
    )
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    from sb3_blocks.evaluation.suite import EvaluationError
    from sb3_blocks.training.averaging import (
        SoupStep,
        greedy_soup,
        last_checkpoints,
        save_average,
        save_model,
        success_scorer,
        zip_path,
    )
    from sb3_blocks.training.config import ConfigError, parse_overrides

    def fail(message: str) -> int:
        print(f"sb3_blocks.average: error: {message}", file=sys.stderr)
        return 2

    given = (("--keep-order", args.keep_order), ("--env-kwargs", args.env_kwargs), ("--start", args.start))
    greedy_only = [flag for flag, value in given if value]
    if args.greedy is None and greedy_only:
        verb = "applies" if len(greedy_only) == 1 else "apply"
        return fail(f"{' and '.join(greedy_only)} only {verb} with --greedy ENV_ID")
    try:
        paths = last_checkpoints(args.run, args.last) if args.run else list(args.models)
        if args.greedy is None:
            output = save_average(paths, args.output, args.device)
            print(f"[sb3_blocks.average] {output}: the mean of {len(paths)} models")
            for path in paths:
                print(f"  {path}")
            return 0
        output = zip_path(args.output)
        record = output.with_suffix(".json")
        for path in (output, record):
            if path.exists():
                raise EvaluationError(f"{path} exists; give another --output or remove it")
        score = success_scorer(args.greedy, args.episodes, args.seed, parse_overrides(args.env_kwargs, "env kwarg"))

        def report(step: SoupStep) -> None:
            own = "" if step.own_score is None else f" alone {step.own_score:.3f},"
            verdict = "kept" if step.kept else "left out"
            print(
                f"[sb3_blocks.average]{own} soup {step.score:.3f} ({step.members} in): {verdict} {step.path}",
                flush=True,
            )

        soup, steps = greedy_soup(paths, score, args.keep_order, args.device, on_step=report, start=args.start)
    except (EvaluationError, ConfigError) as error:
        return fail(str(error))
    save_model(soup, output)
    members = [step.path for step in steps if step.kept]
    record.write_text(
        json.dumps(
            {
                "env": args.greedy,
                "env_kwargs": args.env_kwargs,
                "episodes": args.episodes,
                "seed": args.seed,
                "keep_order": args.keep_order,
                "start": args.start,
                "members": members,
                "score": [step.score for step in steps if step.kept][-1],
                "steps": [dataclasses.asdict(step) for step in steps],
            },
            indent=2,
        )
        + "\n"
    )
    print(f"[sb3_blocks.average] {output}: a greedy soup of {len(members)} of {len(paths)} models ({record})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
