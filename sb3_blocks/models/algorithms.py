"""The algorithms by name, and loading a saved model's networks without its replay buffer.

Shared by the CLIs (``--algo``), the evaluation (a zip -> a model), the pretrained models
and the trainer (``-i``, ``--resume``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Optional, Type, Union

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_blocks.models.sac import GraphSAC
from sb3_blocks.models.td3 import GraphTD3

#: ``custom_objects`` for ``load``: the saved model's networks without its replay buffer
#: (a one-slot buffer of SB3's default class instead; HER's would need an env, and the
#: caller's env may have another number of blocks).
WITHOUT_BUFFER: Dict[str, Any] = {
    "replay_buffer_class": None,
    "replay_buffer_kwargs": {},
    "buffer_size": 1,
    "learning_starts": 0,
}


def algorithms() -> Dict[str, Type[BaseAlgorithm]]:
    """Algorithms known by name (``tqc`` where sb3-contrib is installed): our subclasses of
    SB3's SAC and TD3 and sb3-contrib's TQC.  ``sac`` is :class:`~sb3_blocks.models.GraphSAC`,
    SAC with the leaner gradient step (the same updates; :mod:`sb3_blocks.models.sac`);
    ``td3`` and ``tqc`` are :class:`~sb3_blocks.models.GraphTD3` and ``GraphTQC``, the
    algorithms themselves.  All three store the action an env reports as executed
    (:mod:`sb3_blocks.models.executed`, for training wrappers that act in the agent's place)."""
    algos: Dict[str, Type[BaseAlgorithm]] = {"sac": GraphSAC, "td3": GraphTD3}
    try:
        from sb3_blocks.models.tqc import GraphTQC

        algos["tqc"] = GraphTQC
    except ImportError:  # pragma: no cover - sb3-contrib is optional
        pass
    return algos


def load_networks(algo_class: Type[BaseAlgorithm], path: Union[str, Path], device: str = "cpu") -> BaseAlgorithm:
    """``algo_class.load(path)`` without an env and without allocating its replay buffer:
    policy, optimizers and alpha, for evaluation or to start another run from.

    Security: a model zip is a pickle, and loading it runs the code it holds; load only
    files you trust.  Nothing here checks where the file came from.

    :param algo_class: the algorithm the zip was saved by (e.g. ``SAC``)
    :param path: the model zip
    :param device: torch device to load onto
    :return: the loaded algorithm, with a one-slot replay buffer of SB3's default class
    """
    return algo_class.load(path, device=device, custom_objects=WITHOUT_BUFFER)


def saved_algorithm(path: Union[str, Path]) -> Optional[str]:
    """The name (in :func:`algorithms`) of the algorithm that saved the model zip at ``path``.

    The zip does not name its algorithm, but it holds its policy class: the algorithm whose
    ``MlpPolicy`` that class derives from (so a TQC zip is TQC's, not SAC's, whose ``load``
    would also accept it).  Security: reading the zip unpickles it; read only files you trust.

    :param path: the model zip
    :return: the algorithm's name, or None for an unreadable zip or a policy of none of them
    """
    try:
        data = load_from_zip_file(path, device="cpu", custom_objects=WITHOUT_BUFFER, print_system_info=False)[0]
    except Exception:  # not a readable SB3 zip: the caller's load reports it
        return None
    policy_class = (data or {}).get("policy_class")
    for name, algo in algorithms().items():
        if isinstance(policy_class, type) and issubclass(policy_class, algo.policy_aliases.get("MlpPolicy", ())):
            return name
    return None


__all__ = ["WITHOUT_BUFFER", "algorithms", "load_networks", "saved_algorithm"]
