"""Hyperparameter files, Python configs and command-line overrides -> SB3 keyword arguments.

Files follow rl-zoo3's format: a mapping keyed by env id, with an optional ``default``
entry that an env id without its own entry falls back to (keys of the env's entry override
the default's).  A YAML file (``.yml`` / ``.yaml``) holds plain values; strings such as
``"dict(net_arch=[64])"`` are evaluated in a small namespace (see :func:`evaluate_string`),
as rl-zoo3 does.  A Python file (``.py``) exports ``hyperparams = {env_id: {...}}`` and may
use any class directly.

Besides the algorithm's constructor arguments an entry may hold these keys:

* ``n_timesteps``: the training budget (env steps);
* ``policy``: an SB3 alias (``MultiInputPolicy``), our alias ``GraphPolicy`` or a dotted path;
* ``n_envs``: parallel training envs (``SubprocVecEnv`` above 1);
* ``env_kwargs``: constructor arguments of the training env;
* ``eval_env_kwargs``: constructor arguments of the evaluation env (default: none, so
  training-only help such as ``p_start_in_gripper`` does not flatter the evaluation).

Security: as in rl-zoo3, hyperparameter files are code.  String values (and ``-params``
overrides) are evaluated as Python expressions with ``eval`` (the namespace is small but
holds ``torch``, so it is no sandbox), dotted paths are imported, and a ``.py`` config is
executed: use only config files you trust.
"""

from __future__ import annotations

import ast
import copy
import difflib
import importlib
import importlib.util
import inspect
import os
import warnings
from typing import Any, Dict, Iterable, Mapping, Optional, Type

import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.her import HerReplayBuffer

#: Keys of a hyperparameter entry that are not constructor arguments of the algorithm.
META_KEYS = ("n_timesteps", "policy", "n_envs", "env_kwargs", "eval_env_kwargs")


class ConfigError(ValueError):
    """A configuration that cannot be used; the message says what to fix."""


def _namespace() -> Dict[str, Any]:
    import torch
    from torch import nn

    names: Dict[str, Any] = {"dict": dict, "list": list, "tuple": tuple, "nn": nn, "torch": torch}
    names["HerReplayBuffer"] = HerReplayBuffer
    try:
        import sb3_blocks.models as models

        names.update({name: getattr(models, name) for name in getattr(models, "__all__", [])})
    except ImportError:  # pragma: no cover - models are part of the package
        pass
    return names


def evaluate_string(text: str) -> Any:
    """A Python literal (``3e-4``, ``[64, 64]``) or an expression over a small namespace
    (``dict``, ``list``, ``tuple``, ``nn``, ``torch``, ``HerReplayBuffer`` and the classes of
    :mod:`sb3_blocks.models`), e.g. ``dict(net_arch=[64])``; anything else stays a string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError:
        return text
    allowed = set(_namespace())
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id not in allowed:
            return text
    return eval(compile(tree, "<hyperparameter>", "eval"), {"__builtins__": {}}, _namespace())


def resolve_object(value: Any, what: str) -> Any:
    """A class from a dotted path ``package.module.Name`` (other values pass through)."""
    if not isinstance(value, str) or "." not in value:
        return value
    module_name, _, name = value.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError) as error:
        raise ConfigError(f"cannot import {what} {value!r}: {error}") from error


def _looks_like_class_path(value: Any) -> bool:
    """``package.module.Class`` (as :func:`plain` writes classes)."""
    return isinstance(value, str) and "." in value and value.rpartition(".")[2][:1].isupper() and " " not in value


def load_file(path: str) -> Dict[str, Dict[str, Any]]:
    """Read a hyperparameter file (YAML or Python) into ``{entry: {key: value}}``."""
    if not os.path.isfile(path):
        raise ConfigError(f"hyperparameter file not found: {path}")
    if path.endswith(".py"):
        spec = importlib.util.spec_from_file_location("_sb3_blocks_conf", path)
        if spec is None or spec.loader is None:
            raise ConfigError(f"cannot load Python config {path}")
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
        except Exception as error:
            raise ConfigError(f"error in Python config {path}: {type(error).__name__}: {error}") from error
        data = getattr(module, "hyperparams", None)
        if data is None:
            raise ConfigError(f"Python config {path} must define a dict named 'hyperparams'")
    elif path.endswith((".yml", ".yaml")):
        try:
            with open(path) as file:
                data = yaml.safe_load(file)
        except yaml.YAMLError as error:
            first = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise ConfigError(f"malformed YAML in {path}: {first}") from error
    else:
        raise ConfigError(f"hyperparameter file must end in .yml, .yaml or .py: {path}")
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ConfigError(f"{path} must map env ids (or 'default') to dicts of hyperparameters")
    return data


def select_entry(data: Mapping[str, Mapping[str, Any]], env_id: str, path: str = "config") -> Dict[str, Any]:
    """The entry for ``env_id``: ``default`` updated with the env's own keys."""
    if env_id not in data and "default" not in data:
        raise ConfigError(f"{path} has no entry for {env_id} and no 'default' entry")
    entry = copy.deepcopy(dict(data.get("default", {})))
    entry.update(copy.deepcopy(dict(data.get(env_id, {}))))
    return entry


def valid_keys(algo_class: Type[BaseAlgorithm]) -> Iterable[str]:
    """The config keys ``algo_class`` accepts: its constructor's named arguments, and those of
    the base classes it forwards ``**kwargs`` to (e.g. ``GraphSAC``'s own plus SAC's), and
    the :data:`META_KEYS`; not the command-line flags."""
    params: set = set()
    for cls in algo_class.__mro__:
        if "__init__" not in vars(cls):
            continue
        signature = inspect.signature(vars(cls)["__init__"]).parameters
        params |= {name for name, p in signature.items() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if not any(p.kind == p.VAR_KEYWORD for p in signature.values()):
            break
    # seed, device, verbose and tensorboard_log are command-line flags, not config entries
    excluded = {"self", "policy", "env", "kwargs", "_init_setup_model", "seed", "device", "verbose", "tensorboard_log"}
    return sorted(set(params) - excluded | set(META_KEYS))


def check_keys(hyperparams: Mapping[str, Any], algo_class: Type[BaseAlgorithm]) -> None:
    """Raise a :class:`ConfigError` naming the first unknown key and the closest valid one."""
    valid = list(valid_keys(algo_class))
    for key in hyperparams:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"unknown hyperparameter {key!r} for {algo_class.__name__}{hint} (valid: {', '.join(valid)})"
            )


def require_env_id(env_id: str) -> None:
    """:func:`sb3_blocks.envs.registration.check_env_id`, its error as a :class:`ConfigError`."""
    from sb3_blocks.envs.registration import check_env_id

    try:
        check_env_id(env_id)
    except ValueError as error:
        raise ConfigError(str(error)) from error


def parse_overrides(items: Optional[Iterable[str]], what: str = "hyperparameter") -> Dict[str, Any]:
    """``["lr:3e-4", "policy_kwargs:dict(net_arch=[16])"]`` -> ``{"lr": 0.0003, ...}``."""
    out: Dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"{what} override {item!r} must look like key:value")
        out[key] = evaluate_string(value)
    return out


def _policy_kwargs(hyperparams: Mapping[str, Any]) -> Dict[str, Any]:
    policy_kwargs = hyperparams.get("policy_kwargs") or {}
    if isinstance(policy_kwargs, str):
        policy_kwargs = evaluate_string(policy_kwargs)
    if not isinstance(policy_kwargs, dict):
        raise ConfigError(f"policy_kwargs must be a dict, got {policy_kwargs!r}")
    return policy_kwargs


def network_of(hyperparams: Mapping[str, Any]) -> str:
    """The relational core a config entry's graph policy uses (``gatv2`` unless its
    ``policy_kwargs.features_extractor_kwargs`` names another)."""
    extractor_kwargs = _policy_kwargs(hyperparams).get("features_extractor_kwargs") or {}
    return str(extractor_kwargs.get("network", "gatv2"))


def with_network(hyperparams: Mapping[str, Any], network: Optional[str]) -> Dict[str, Any]:
    """A copy of ``hyperparams`` whose graph policy uses the relational core ``network``
    (``policy_kwargs.features_extractor_kwargs.network``, for the actor and the critics),
    the other ``policy_kwargs`` kept; an unchanged copy when ``network`` is None.

    :param hyperparams: a config entry (``policy_kwargs`` a dict or a ``"dict(...)"`` string)
    :param network: one of :data:`sb3_blocks.models.NETWORKS`, or None
    :raises ConfigError: for an unknown name, or a policy without our graph extractor
    :warns UserWarning: naming the entry's extractor settings that ``network`` does not take,
        which are dropped
    """
    if network is None:
        return dict(hyperparams)
    from sb3_blocks.models import NETWORKS, GraphFeaturesExtractor, GraphSACPolicy
    from sb3_blocks.models.policies import GraphPolicyOptions

    if network not in NETWORKS:
        raise ConfigError(f"unknown network {network!r}; valid: {', '.join(NETWORKS)}")
    out = dict(hyperparams)
    policy_kwargs = _policy_kwargs(out)
    named = out.get("policy", "MultiInputPolicy")
    policy = GraphSACPolicy if named == "GraphPolicy" else resolve_object(named, "policy")
    graph_policy = isinstance(policy, type) and issubclass(policy, (GraphSACPolicy, GraphPolicyOptions))
    extractor = resolve_object(policy_kwargs.get("features_extractor_class"), "features_extractor_class")
    if not graph_policy and not (isinstance(extractor, type) and issubclass(extractor, GraphFeaturesExtractor)):
        raise ConfigError(
            f"network {network!r} needs the graph policy: set policy: GraphPolicy, or "
            "policy_kwargs features_extractor_class=GraphFeaturesExtractor (the entry has "
            f"policy {named!r})"
        )
    # Settings of the entry's core that the new one does not take (e.g. GATv2's heads for
    # DeepSet) are dropped, with a warning that names them.
    extractor_kwargs, dropped = GraphFeaturesExtractor.keywords_for(
        network, dict(policy_kwargs.get("features_extractor_kwargs") or {})
    )
    if dropped:
        warnings.warn(
            f"network {network!r} does not take "
            + ", ".join(f"{key}={value!r}" for key, value in dropped.items())
            + " (features_extractor_kwargs of the config entry): dropped",
            stacklevel=2,
        )
    out["policy_kwargs"] = {**policy_kwargs, "features_extractor_kwargs": extractor_kwargs}
    return out


def resolve(hyperparams: Mapping[str, Any], algo_class: Type[BaseAlgorithm]) -> Dict[str, Any]:
    """Evaluate strings and dotted paths into objects; return a fresh dict."""
    check_keys(hyperparams, algo_class)
    out: Dict[str, Any] = {}
    for key, value in hyperparams.items():
        if isinstance(value, str) and key not in ("policy",):
            value = evaluate_string(value)
        if key in ("replay_buffer_class", "action_noise"):
            value = resolve_object(value, key)
            if value == "HerReplayBuffer":
                value = HerReplayBuffer
        if key == "policy_kwargs" and isinstance(value, dict):
            value = {k: resolve_object(v, k) if _looks_like_class_path(v) else v for k, v in value.items()}
        out[key] = value
    if "policy" in out:
        out["policy"] = resolve_policy(out["policy"], algo_class)
    for key in ("replay_buffer_kwargs", "policy_kwargs", "env_kwargs", "eval_env_kwargs"):
        if key in out and not isinstance(out[key], dict):
            raise ConfigError(f"{key} must be a dict, got {out[key]!r}")
    return out


def graph_policy_aliases(algo_class: Type[BaseAlgorithm]) -> Dict[str, Type[Any]]:
    """The policy aliases of our subclass of ``algo_class`` (``GraphSAC``, ``GraphTD3`` or
    ``GraphTQC``, for SAC, TD3, TQC and their subclasses): ``GraphPolicy`` among them; empty
    for another algorithm."""
    from sb3_blocks import models

    # Each subclasses the algorithm it is named after (its last base; the first is
    # ExecutedActionMixin) and adds policy aliases.
    for graph_algo in (models.GraphSAC, models.GraphTD3, getattr(models, "GraphTQC", None)):
        if graph_algo is not None and issubclass(algo_class, graph_algo.__bases__[-1]):
            return dict(graph_algo.policy_aliases)
    return {}


def resolve_policy(policy: Any, algo_class: Type[BaseAlgorithm]) -> Any:
    """An alias of ``algo_class``, our ``GraphPolicy`` alias, or a dotted path to a class."""
    if not isinstance(policy, str):
        return policy
    aliases = {**getattr(algo_class, "policy_aliases", {}), **graph_policy_aliases(algo_class)}
    if policy in aliases:
        return aliases[policy]
    if "." in policy:
        return resolve_object(policy, "policy")
    raise ConfigError(f"unknown policy {policy!r} for {algo_class.__name__}; valid: {', '.join(sorted(aliases))}")


def plain(value: Any) -> Any:
    """A YAML-friendly copy of a resolved value (classes as dotted paths)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, type) or callable(value):
        return f"{value.__module__}.{value.__qualname__}"
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)
