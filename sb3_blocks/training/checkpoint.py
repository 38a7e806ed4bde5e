"""Full-state checkpoints: written atomically, verified on load, the last K kept.

A checkpoint is a folder ``<run>/checkpoints/step_<num_timesteps>/`` holding

* ``model.zip``: the SB3 save (policy, actor / critic / target weights, every optimizer,
  ``log_ent_coef`` and its optimizer, num_timesteps, schedules);
* ``replay_buffer.pkl``: the replay buffer (HER episodes included), when the model has one;
* ``state.json``: the run's own state (curriculum stage, stage history, budget);
* ``ema_model.zip``: with the curriculum's ``ema_horizon``, the model with the policy's
  moving average in place of its weights (:mod:`sb3_blocks.training.ema`);
* ``manifest.json``: num_timesteps, stage, env id, versions, and the size and SHA-256 of
  every file above.  It is written last.

The folder is assembled under a temporary name and renamed into place, so a run killed at
any moment leaves either a complete checkpoint or a temporary folder that is ignored (and
removed by the next save).  :func:`latest_checkpoint` returns the newest folder whose files
match its manifest.

Security: ``model.zip`` and ``replay_buffer.pkl`` are pickles, and loading them (``--resume``,
:func:`~sb3_blocks.models.algorithms.load_networks`) runs the code they hold: resume only
from checkpoints you trust.  The
manifest's SHA-256 hashes, which :func:`latest_checkpoint` checks before ``--resume`` uses a
checkpoint (a checkpoint that does not match is skipped for the next older one), detect a
truncated or damaged file: integrity, not authenticity, since whoever can change the files
can rewrite the manifest as well.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional

from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

MODEL_FILE = "model.zip"
BUFFER_FILE = "replay_buffer.pkl"
STATE_FILE = "state.json"
EMA_FILE = "ema_model.zip"
MANIFEST_FILE = "manifest.json"
PREFIX = "step_"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, incomplete or does not match its manifest."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for chunk in iter(lambda: file.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as file:
        json.dump(data, file, indent=2, sort_keys=True)
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, path)


def versions() -> Dict[str, str]:
    """Versions of the packages a checkpoint depends on."""
    import gymnasium
    import mujoco
    import numpy
    import stable_baselines3
    import torch

    import sb3_blocks

    return {
        "sb3_blocks": sb3_blocks.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "numpy": numpy.__version__,
    }


def save_checkpoint(
    run_dir: Path,
    model: OffPolicyAlgorithm,
    state: Dict[str, Any],
    keep: int = 2,
    with_buffer: bool = True,
    extra: Optional[Mapping[str, Callable[[Path], None]]] = None,
) -> Path:
    """Write a complete checkpoint of ``model`` and ``state`` and keep the newest ``keep``.

    :param run_dir: the run folder (checkpoints go to ``run_dir/checkpoints``)
    :param model: the algorithm
    :param state: JSON-serialisable run state (must contain ``stage`` and ``env_id``)
    :param keep: how many checkpoints to keep (>= 1)
    :param with_buffer: also save the replay buffer
    :param extra: more files, by name: each function writes its file at the path it is given
        (e.g. :data:`EMA_FILE`); they are hashed in the manifest as the others are
    :return: the checkpoint folder
    """
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(".tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-"))
    model.save(tmp / MODEL_FILE)
    files = [MODEL_FILE]
    if with_buffer and getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(tmp / BUFFER_FILE)
        files.append(BUFFER_FILE)
    for name, write in (extra or {}).items():
        write(tmp / name)
        files.append(name)
    with open(tmp / STATE_FILE, "w") as file:
        json.dump(state, file, indent=2, sort_keys=True)
    files.append(STATE_FILE)
    for name in files:
        with open(tmp / name, "rb+") as file:
            os.fsync(file.fileno())
    manifest = {
        "num_timesteps": int(model.num_timesteps),
        "stage": state.get("stage"),
        "env_id": state.get("env_id"),
        "algo": type(model).__name__,
        "versions": versions(),
        "files": {name: {"size": (tmp / name).stat().st_size, "sha256": _sha256(tmp / name)} for name in files},
    }
    write_json_atomic(tmp / MANIFEST_FILE, manifest)
    _fsync_dir(tmp)
    final = root / f"{PREFIX}{int(model.num_timesteps):012d}"
    if final.exists():  # same step saved twice (e.g. at a stage advance): replace it
        old = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-old-"))
        os.replace(final, old / "ckpt")
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)
    _fsync_dir(root)
    for stale in list_checkpoints(run_dir)[: -max(1, keep)]:
        shutil.rmtree(stale, ignore_errors=True)
    return final


def list_checkpoints(run_dir: Path) -> List[Path]:
    """Checkpoint folders of a run, oldest first (complete or not)."""
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith(PREFIX))


def read_manifest(path: Path, verify: bool = True) -> Dict[str, Any]:
    """The manifest of checkpoint ``path``; with ``verify``, check every file's size and hash.

    :raises CheckpointError: naming the missing or damaged file
    """
    path = Path(path)
    try:
        with open(path / MANIFEST_FILE) as file:
            manifest = json.load(file)
    except FileNotFoundError as error:
        raise CheckpointError(f"checkpoint {path} has no {MANIFEST_FILE} (incomplete)") from error
    except json.JSONDecodeError as error:
        raise CheckpointError(f"checkpoint {path} has a corrupt {MANIFEST_FILE}: {error}") from error
    if verify:
        for name, meta in manifest.get("files", {}).items():
            target = path / name
            if not target.is_file():
                raise CheckpointError(f"checkpoint {path} is missing {name}")
            if target.stat().st_size != meta["size"] or _sha256(target) != meta["sha256"]:
                raise CheckpointError(f"checkpoint {path}: {name} does not match its manifest (corrupt)")
    return manifest


def complete_checkpoints(run_dir: Path) -> Iterator[Path]:
    """The checkpoints whose files match their manifests, newest first (each is verified
    only when the iteration reaches it)."""
    for path in reversed(list_checkpoints(run_dir)):
        try:
            read_manifest(path)
        except CheckpointError:
            continue
        yield path


def latest_checkpoint(run_dir: Path) -> Optional[Path]:
    """The newest checkpoint whose files match its manifest, or ``None``."""
    return next(complete_checkpoints(run_dir), None)


def read_state(path: Path) -> Dict[str, Any]:
    """The run state stored in checkpoint ``path``."""
    with open(Path(path) / STATE_FILE) as file:
        return json.load(file)
