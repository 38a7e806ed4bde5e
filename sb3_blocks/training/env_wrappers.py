"""A stage's ``env_wrapper``: gymnasium wrappers of its training env, named in a config file.

The format is rl-zoo3's ``env_wrapper`` hyperparameter: a class path, a one-key mapping from a
class path to its keyword arguments, or a list of those (applied in order, the first
innermost)::

    env_wrapper:
      - sb3_blocks.envs.wrappers.ScriptedTakeover: {probability: 0.3, stall_steps: 20}

The wrappers are applied to the training env only (evaluations never see them), inside SB3's
``Monitor``, so that the monitor files record the episodes as the wrappers shape them (rl-zoo3
applies its ``env_wrapper`` outside; here a wrapper may lengthen an episode, e.g.
:class:`~sb3_blocks.envs.wrappers.ScriptedTakeover`'s ``extra_steps``, and a Monitor outside
it would refuse the steps past the end it saw).
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any, Callable, Dict, List, Optional, Tuple

import gymnasium as gym

from sb3_blocks.training.config import ConfigError

WrapperSpec = Any  # a str, a {str: {...}} mapping, or a list of them


def _resolve(path: Any, where: str) -> type:
    if not isinstance(path, str) or "." not in path:
        raise ConfigError(f"{where}: env_wrapper entries name a class as 'package.module.Class', got {path!r}")
    module_name, _, class_name = path.rpartition(".")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ConfigError(f"{where}: env_wrapper {path!r}: cannot import {module_name!r} ({error})") from error
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, gym.Wrapper)):
        raise ConfigError(f"{where}: env_wrapper {path!r} is not a gymnasium.Wrapper class in {module_name}")
    return cls


def parse_wrappers(spec: WrapperSpec, where: str = "stage") -> List[Tuple[type, Dict[str, Any]]]:
    """The wrapper classes and keyword arguments of ``spec``, checked (import, keywords).

    :param spec: ``None``, a class path, ``{path: kwargs}``, or a list of those
    :param where: what to name in error messages (e.g. ``"stage 3 of curriculum.yml"``)
    :raises ConfigError: naming the entry to fix
    """
    if spec is None:
        return []
    entries = spec if isinstance(spec, list) else [spec]
    wrappers = []
    for entry in entries:
        if isinstance(entry, dict):
            if len(entry) != 1:
                raise ConfigError(
                    f"{where}: an env_wrapper mapping has one key (the class path) and its keyword arguments, "
                    f"got {entry!r}"
                )
            path, kwargs = next(iter(entry.items()))
            kwargs = {} if kwargs is None else kwargs
            if not isinstance(kwargs, dict):
                raise ConfigError(f"{where}: env_wrapper {path!r}: keyword arguments must be a mapping, got {kwargs!r}")
        else:
            path, kwargs = entry, {}
        cls = _resolve(path, where)
        try:
            inspect.signature(cls).bind(None, **kwargs)
        except TypeError as error:
            raise ConfigError(f"{where}: env_wrapper {path!r}: {error}") from error
        wrappers.append((cls, dict(kwargs)))
    return wrappers


def wrapper_class(spec: WrapperSpec, where: str = "stage") -> Optional[Callable[[gym.Env], gym.Env]]:
    """One callable that applies every wrapper of ``spec`` to an env, in order, or ``None`` when
    there is none."""
    wrappers = parse_wrappers(spec, where)
    if not wrappers:
        return None

    def wrap(env: gym.Env) -> gym.Env:
        for cls, kwargs in wrappers:
            env = cls(env, **kwargs)
        return env

    return wrap
