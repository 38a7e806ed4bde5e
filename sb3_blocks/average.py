"""Average the weights of saved models into one: ``python -m sb3_blocks.average``.

The mean of the policies of a run's last checkpoints, or of the model zips given (see
:mod:`sb3_blocks.training.averaging`), saved as a model zip that ``evaluate --model`` and
``train -i`` take.  The output is never overwritten.  Model zips are pickles: average only
models you trust.  Examples::

    python -m sb3_blocks.average --run logs/sac/paper_1 --last 3 --output averaged.zip
    python -m sb3_blocks.average --models a/model.zip b/model.zip --output averaged.zip
"""

from __future__ import annotations

import argparse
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
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    from sb3_blocks.evaluation.suite import EvaluationError
    from sb3_blocks.training.averaging import last_checkpoints, save_average

    try:
        paths = last_checkpoints(args.run, args.last) if args.run else list(args.models)
        output = save_average(paths, args.output, args.device)
    except EvaluationError as error:
        print(f"sb3_blocks.average: error: {error}", file=sys.stderr)
        return 2
    print(f"[sb3_blocks.average] {output}: the mean of {len(paths)} models")
    for path in paths:
        print(f"  {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
