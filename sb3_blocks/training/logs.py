"""A run's SB3 logger, whose ``progress.csv`` survives ``--resume``.

SB3's :func:`~stable_baselines3.common.logger.configure` opens ``progress.csv`` for writing,
which empties the file a resumed run had written.  :func:`run_logger` keeps its rows up to
the step the run resumes from (the rows logged after that checkpoint describe steps the
resumed run takes again) and appends the new ones below, under the same header.  New
columns that appear later are added by SB3's CSV writer as usual (the old rows get empty
cells).  While the file is rewritten its old content waits in ``progress.csv.bak``, removed
once the kept rows are on disk.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
from pathlib import Path
from typing import List, Optional, Sequence

from stable_baselines3.common.logger import CSVOutputFormat, Logger, configure

#: The CSV column that orders the rows.
STEP_COLUMN = "time/total_timesteps"


def rows_up_to(path: Path, step: int) -> Optional[List[str]]:
    """The header and the rows of the CSV file ``path`` whose ``time/total_timesteps`` is
    at most ``step``, as lines (newline included), or None if there is no such file or it
    has no header.

    :param path: a ``progress.csv`` written by SB3's CSV logger
    :param step: the last step to keep
    :raises ValueError: if the file has a header without the ``time/total_timesteps`` column
    """
    if not path.is_file():
        return None
    lines = path.read_text().splitlines(keepends=True)
    if not lines or not lines[0].strip():
        return None
    header = next(csv.reader([lines[0]]))
    if STEP_COLUMN not in header:
        raise ValueError(f"{path} has no {STEP_COLUMN!r} column: not a progress.csv of SB3's logger")
    column = header.index(STEP_COLUMN)
    kept = [lines[0] if lines[0].endswith("\n") else lines[0] + "\n"]
    for line in lines[1:]:
        cells = next(csv.reader([line]), [])
        if len(cells) > column and cells[column] and float(cells[column]) <= step:
            kept.append(line if line.endswith("\n") else line + "\n")
    return kept


def run_logger(folder: str, formats: Sequence[str], resumed_at: Optional[int] = None) -> Logger:
    """SB3's logger writing ``formats`` into ``folder``; for a run resumed at step
    ``resumed_at``, its ``progress.csv`` keeps the earlier rows up to that step.

    :param folder: the logs folder
    :param formats: SB3 output formats, e.g. ``["csv", "tensorboard"]``
    :param resumed_at: the step of the checkpoint the run resumes from (None: a new run,
        SB3's behaviour)
    :return: the logger, for ``model.set_logger``
    """
    path = Path(folder) / "progress.csv"
    kept = rows_up_to(path, resumed_at) if resumed_at is not None else None
    backup = path.with_name(path.name + ".bak")
    if kept:
        shutil.copy2(path, backup)  # SB3's configure empties progress.csv
    logger = configure(folder, list(formats))
    if kept:
        for output in logger.output_formats:
            if isinstance(output, CSVOutputFormat):
                output.keys = next(csv.reader(io.StringIO(kept[0])))
                output.file.writelines(kept)
                output.file.flush()
                os.fsync(output.file.fileno())
        backup.unlink()
    return logger


__all__ = ["STEP_COLUMN", "rows_up_to", "run_logger"]
