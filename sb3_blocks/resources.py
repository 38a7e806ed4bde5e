"""The files that ship with sb3-blocks: hyperparameter files, curricula, pretrained models.

They live at the top level of the repository (``hyperparams/``, ``hyperparams/curriculum/``,
``models/<name>/``) and are installed inside the package as ``sb3_blocks/_data/`` (symlinks
in the checkout, copies in a wheel; see ``setup.cfg``).  Each is looked for in this order:

1. a path the user gives (``-conf FILE``, ``--curriculum FILE``, ``-i MODEL_ZIP``): a file
   that exists is always used as it is;
2. the checkout this package was imported from (its top-level ``hyperparams/``, ``models/``),
   so that an editable install sees the working tree's edits;
3. the installed package data (``site-packages/sb3_blocks/_data/``).

Pretrained models are found by name: every ``models/<name>/`` that holds a ``model.zip``
(see :func:`pretrained_models` and :func:`load_pretrained`).

Security: model zips are pickles, and loading one runs the code it holds; load only models
you trust (the ones shipped here were trained by this project's maintainers).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, List, Optional

_PACKAGE = Path(__file__).resolve().parent
#: The folder above the package: a checkout's root, or ``site-packages`` in an install.
_CHECKOUT = _PACKAGE.parent
#: Where a wheel puts the shipped files.
_PACKAGE_DATA = _PACKAGE / "_data"

MODEL_FILE = "model.zip"


class ResourceError(ValueError):
    """A shipped file or pretrained model that cannot be found; the message says what exists."""


def is_checkout(root: Optional[Path] = None) -> bool:
    """Whether ``root`` is a source checkout of sb3-blocks (and not, e.g., site-packages).

    :param root: a folder (default: the one above the imported package)
    """
    root = _CHECKOUT if root is None else root
    return (root / "setup.cfg").is_file() and (root / "sb3_blocks").is_dir()


def search_roots() -> List[Path]:
    """The folders that may hold ``hyperparams/`` and ``models/``, in lookup order: the
    checkout (when the package was imported from one), then the installed package data."""
    return [_CHECKOUT, _PACKAGE_DATA] if is_checkout() else [_PACKAGE_DATA]


def data_dir(name: str) -> Path:
    """The first existing ``<root>/<name>`` over :func:`search_roots` (``hyperparams`` or
    ``models``); the installed location when none exists, so that error messages name it.

    :param name: a top-level folder of the repository
    """
    for root in search_roots():
        if (root / name).is_dir():
            return root / name
    return _PACKAGE_DATA / name


def hyperparams_dir() -> Path:
    """The folder of the shipped hyperparameter files (``hyperparams/``)."""
    return data_dir("hyperparams")


def shipped_path(given: str, folder: str) -> Optional[Path]:
    """``folder/REST`` (e.g. ``models/first_stage/model.zip``) in the shipped files (see
    :func:`data_dir`) if ``given`` starts with ``folder`` and that file or folder exists.

    :param given: a relative path as the README writes it
    :param folder: ``hyperparams`` or ``models``
    """
    parts = Path(given).parts
    if len(parts) > 1 and parts[0] == folder:
        candidate = data_dir(folder).joinpath(*parts[1:])
        if candidate.exists():
            return candidate
    return None


def config_file(given: Optional[str], default: str) -> str:
    """The config file to read for a ``-conf`` / ``--curriculum`` argument.

    ``given`` is used as it is when it names an existing file.  A path that does not exist
    but starts with ``hyperparams/`` (as the README's examples do, e.g.
    ``hyperparams/curriculum/first_stage.yml``) is looked up in the shipped files, so the
    examples also work outside a checkout.  Otherwise ``given`` comes back unchanged and the
    reader reports it missing.  Without ``given``, the shipped ``default``.

    :param given: the user's path, or None
    :param default: a path relative to ``hyperparams/``, e.g. ``sac.yml`` or
        ``curriculum/paper.yml``
    :return: the path to read
    """
    if given is None:
        return str(hyperparams_dir() / default)
    if os.path.isfile(given):
        return given
    shipped = shipped_path(given, "hyperparams")
    return str(shipped) if shipped is not None and shipped.is_file() else given


def pretrained_models() -> Dict[str, Path]:
    """The pretrained models by name: ``{name: path of models/<name>/model.zip}``, sorted."""
    folder = data_dir("models")
    if not folder.is_dir():
        return {}
    return {p.parent.name: p for p in sorted(folder.glob(f"*/{MODEL_FILE}"))}


def pretrained_path(name: str) -> Path:
    """The ``model.zip`` of the pretrained model ``name``.

    :param name: a folder name under ``models/``, e.g. ``first_stage``
    :raises ResourceError: for an unknown name, listing the available ones
    """
    models = pretrained_models()
    if name not in models:
        available = ", ".join(models) or "none installed"
        raise ResourceError(f"unknown pretrained model {name!r}; available: {available}")
    return models[name]


def looks_like_name(value: str) -> bool:
    """Whether a ``--model`` / ``-i`` argument is a bare name (no folder, no ``.zip``)."""
    return os.sep not in value and "/" not in value and not value.endswith(".zip")


def model_argument(value: str) -> str:
    """A ``--model`` / ``-i`` argument as a path: an existing file or folder wins; else a path
    under ``models/`` as the README writes it (``models/first_stage/model.zip``) is looked up
    in the shipped files (see :func:`shipped_path`), and a bare name of a pretrained model
    gives its ``model.zip``; else the argument unchanged (the loader then says it is missing).

    :param value: a model zip, a run folder or a pretrained model's name
    :raises ResourceError: for a bare name that is neither a file nor a pretrained model
    """
    if os.path.exists(value) or os.path.isfile(f"{value}.zip"):
        return value
    shipped = shipped_path(value, "models")
    if shipped is not None:
        return str(shipped)
    return str(pretrained_path(value)) if looks_like_name(value) else value


def load_pretrained(name: str, device: str = "cpu") -> Any:
    """Load a pretrained model by name (see :func:`pretrained_models`) for prediction or
    evaluation, without an env and without allocating a replay buffer.  Its algorithm is
    read from the model's ``config.yml`` (SAC when absent).  A graph policy runs on any
    number of blocks: :func:`sb3_blocks.evaluation.policy_for` rebuilds it for another env's
    observation space.  To train on from it, use ``python -m sb3_blocks.train -i NAME``.

    Security: a model zip is a pickle, and loading it runs the code it holds.  The shipped
    models come with the package; do not put files you do not trust into ``models/``.

    :param name: the model's name, e.g. ``first_stage``
    :param device: torch device
    :return: the loaded SB3 algorithm (e.g. a ``SAC``)
    :raises ResourceError: for an unknown name (listing the available ones), or a model
        whose algorithm is not installed
    """
    import yaml

    from sb3_blocks.models.algorithms import algorithms, load_networks

    path = pretrained_path(name)
    algo = "sac"
    config = path.parent / "config.yml"
    if config.is_file():
        with open(config) as file:
            algo = str((yaml.safe_load(file) or {}).get("algo") or algo)
    algos = algorithms()
    if algo not in algos:
        raise ResourceError(
            f"pretrained model {name!r} needs algorithm {algo!r} (install sb3-contrib for tqc); "
            f"installed: {', '.join(algos)}"
        )
    return load_networks(algos[algo], path, device)
