"""Where a study lives: an Optuna journal file (one machine) or a database (several), with
heartbeats so that the trial of a worker that died is failed and run again."""

from __future__ import annotations

import os
import random
import time
import warnings
from pathlib import Path
from typing import Any, Dict, Optional

from sb3_blocks.training.config import (
    ConfigError,
)

JOURNAL_FILE = "study.journal"
#: Tries to open a database whose tables another worker may be creating at the same moment.
RDB_ATTEMPTS = 5
#: Seconds between the heartbeats of a running trial in a database storage (default); this
#: environment variable changes it.
HEARTBEAT_INTERVAL = 60
HEARTBEAT_ENV = "SB3_BLOCKS_TUNE_HEARTBEAT"
#: A running trial whose worker has not beaten for this many intervals is failed as stale.
GRACE_INTERVALS = 3
#: How many times the trial of a worker that died is run again (with the same parameters).
MAX_RETRY = 1


# --------------------------------------------------------------------- storage
def describe_storage(storage: Optional[str], folder: Path) -> str:
    """A printable form of the storage (URL passwords hidden)."""
    if storage is None:
        return str(folder / JOURNAL_FILE)
    if "://" in storage:
        try:
            from sqlalchemy.engine import make_url

            return make_url(storage).render_as_string(hide_password=True)
        except Exception:  # an unparsable URL fails properly in open_storage
            return storage
    return storage


def uses_heartbeat(storage: Optional[str]) -> bool:
    """Whether :func:`open_storage` gives ``storage`` heartbeats (database URLs do, journal files not)."""
    return storage is not None and "://" in storage


def heartbeat_interval() -> int:
    """Seconds between the heartbeats of a running trial: ``$SB3_BLOCKS_TUNE_HEARTBEAT``, else 60.

    :raises ConfigError: if the variable is not a whole number of seconds >= 1
    """
    text = os.environ.get(HEARTBEAT_ENV, "").strip()
    if not text:
        return HEARTBEAT_INTERVAL
    value = int(text) if text.isdigit() else 0
    if value < 1:
        raise ConfigError(f"{HEARTBEAT_ENV} must be a whole number of seconds >= 1, got {text!r}")
    return value


def _stale_trial_callback() -> Dict[str, Any]:
    """The RDBStorage keyword that runs a dead worker's trial again, under this Optuna's names
    (``heartbeat_stale_trial_callback`` from 4.9 on, ``failed_trial_callback`` before)."""
    import inspect

    import optuna

    storages = optuna.storages
    retry = getattr(storages, "RetryHeartbeatStaleTrialCallback", None) or storages.RetryFailedTrialCallback
    keywords = inspect.signature(storages.RDBStorage.__init__).parameters
    name = "heartbeat_stale_trial_callback" if "heartbeat_stale_trial_callback" in keywords else "failed_trial_callback"
    return {name: retry(max_retry=MAX_RETRY)}


def open_storage(storage: Optional[str], folder: Path) -> Any:
    """The Optuna storage of a study.

    A database storage has heartbeats: a running trial records one every
    :func:`heartbeat_interval` seconds (default 60, ``$SB3_BLOCKS_TUNE_HEARTBEAT``), and one
    whose worker has not beaten for ``GRACE_INTERVALS`` (3) intervals is failed by the next
    worker that starts a trial or stops at ``max_total_trials``.  Such a trial (its worker was
    killed, its machine lost) is queued again with the same parameters, once (``MAX_RETRY``),
    so that the study still runs its budget; a failed trial that was queued again is not
    counted by :func:`count_trials`.

    :param storage: ``None`` (a journal file ``folder/study.journal``), a journal file path,
        or an SQLAlchemy URL (``sqlite:///x.db``, ``postgresql://user:pw@host:5432/db``)
    :param folder: the study folder
    :raises ConfigError: if the database cannot be opened (driver missing, server down, ...),
        or for a bad ``$SB3_BLOCKS_TUNE_HEARTBEAT``
    """
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    if not uses_heartbeat(storage):
        path = Path(storage) if storage else folder / JOURNAL_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    assert storage is not None
    interval = heartbeat_interval()
    try:
        attempt = 0
        while True:
            attempt += 1
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    return optuna.storages.RDBStorage(
                        storage,
                        engine_kwargs={"pool_pre_ping": True},
                        heartbeat_interval=interval,
                        grace_period=GRACE_INTERVALS * interval,
                        **_stale_trial_callback(),
                    )
            except Exception as error:
                # Workers that start together on an empty database race to create Optuna's
                # tables (PostgreSQL: a unique violation in pg_type); the tables are there after.
                if attempt == RDB_ATTEMPTS or type(error).__name__ not in ("IntegrityError", "ProgrammingError"):
                    raise
                time.sleep(0.5 * attempt + random.random())
    except Exception as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ConfigError(
            f"cannot open storage {describe_storage(storage, folder)}: {type(error).__name__}: {first}"
        ) from error
