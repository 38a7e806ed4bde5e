"""Learning curves: ``python -m sb3_blocks.plot RUN_DIR [RUN_DIR ...] -o curves.png``.

Success rate and return against env steps from the runs' monitor logs (training episodes,
smoothed) and evaluations (``stage_history.json``); curriculum stage starts are marked.
Several run folders (seeds of one configuration) are drawn as their mean with a shaded
min-max band.
"""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sb3_blocks.plot", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("runs", nargs="+", help="run folders (logs/sac/<name>_<k>)")
    p.add_argument("-o", "--output", default="curves.png", help="PNG file to write (default: curves.png)")
    p.add_argument("--window", type=int, default=50, help="training episodes per smoothing window (default: 50)")
    p.add_argument("--title", default=None, help="figure title")
    args = p.parse_args(argv)
    from sb3_blocks.evaluation.media import plot_runs

    try:
        path = plot_runs(args.runs, args.output, window=args.window, title=args.title)
    except (ValueError, OSError) as error:
        print(f"error: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
