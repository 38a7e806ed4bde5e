"""Learning curves: ``python -m sb3_blocks.plot RUN_DIR [RUN_DIR ...] -o curves.png``.

Success rate and return against env steps from the runs' monitor logs (training episodes,
smoothed) and evaluations (``stage_history.json``); curriculum stage starts are marked.
Several run folders (seeds of one configuration) are drawn as their mean with a shaded
min-max band.

With ``--generalisation`` the arguments are instead output folders of
``python -m sb3_blocks.evaluate --suite generalisation`` (their ``results.json``), one per
model, drawn as success against the number of blocks, one line per model (``LABEL=FOLDER``
names a line; the default label is the folder's name)::

    python -m sb3_blocks.plot --generalisation first=eval/first_stage two=eval/two_blocks -o gen.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional


def _evaluations(folders: List[str]) -> Dict[str, List[Dict[str, Any]]]:
    """``{label: rows}`` from ``[LABEL=]FOLDER`` arguments (each folder's ``results.json``)."""
    out: Dict[str, List[Dict[str, Any]]] = {}
    for item in folders:
        label, _, folder = item.rpartition("=") if "=" in item else ("", "", item)
        path = Path(folder) / "results.json"
        if not path.is_file():
            raise ValueError(f"{folder} has no results.json: give output folders of python -m sb3_blocks.evaluate")
        out[label or Path(folder).name] = json.loads(path.read_text())["results"]
    return out


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sb3_blocks.plot", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "runs", nargs="+", help="run folders (logs/sac/<name>_<k>), or with --generalisation evaluation folders"
    )
    p.add_argument(
        "--generalisation",
        action="store_true",
        help="draw success against N from evaluation folders ([LABEL=]FOLDER with a results.json)",
    )
    p.add_argument("-o", "--output", default="curves.png", help="PNG file to write (default: curves.png)")
    p.add_argument("--window", type=int, default=50, help="training episodes per smoothing window (default: 50)")
    p.add_argument("--title", default=None, help="figure title")
    args = p.parse_args(argv)
    from sb3_blocks.evaluation.media import plot_generalisation, plot_runs

    try:
        if args.generalisation:
            path = plot_generalisation(_evaluations(args.runs), args.output, title=args.title or "")
        else:
            path = plot_runs(args.runs, args.output, window=args.window, title=args.title)
    except (ValueError, OSError) as error:
        print(f"error: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
