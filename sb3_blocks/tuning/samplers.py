"""Optuna trial -> hyperparameters of the graph SAC (and of TD3 / TQC with the same keys).

:func:`sample` draws the trial's parameters from a :class:`SearchSpace`; :func:`apply` turns
them into hyperparameters **merged** into the configured entry: sampled graph settings
update ``policy_kwargs["features_extractor_kwargs"]`` (and ``critic_graph_kwargs`` where the
entry sets it), sampled HER settings update ``replay_buffer_kwargs``; every other key of the
entry, a custom ``features_extractor_class`` included, is kept.  (rl-zoo3's own sampler
replaces ``policy_kwargs`` and so drops a custom extractor.)

The default space (:data:`DEFAULT_SPACE`), by parameter name:

===========================  =============================  ===============================
parameter                    values                         sets
===========================  =============================  ===============================
``learning_rate``            log-uniform 1e-4 .. 3e-3       the same key
``gamma``                    0.9, 0.95, 0.98, 0.99          the same key
``tau``                      0.005, 0.01, 0.02, 0.05, 0.08  the same key
``batch_size``               64, 128, 256, 512              the same key
``train_freq``               1, 2, 4, 8, 16                 the same key
``gradient_ratio``           0.5, 1.0                       ``gradient_steps`` (see below)
``n_sampled_goal``           1, 2, 4, 8                     ``replay_buffer_kwargs``
``goal_selection_strategy``  future, final, episode         ``replay_buffer_kwargs``
``embed_dim``                16, 32, 64                     ``features_extractor_kwargs``
``heads``                    1, 2, 4                        ``features_extractor_kwargs``
``n_rounds``                 1, 2, 3                        ``features_extractor_kwargs``
``layer_norm``               True, False                    ``features_extractor_kwargs``
``pooling``                  attention, mean, max, sum      ``features_extractor_kwargs``
``normalize_input``          True, False                    ``features_extractor_kwargs``
===========================  =============================  ===============================

``gradient_steps = max(1, round(gradient_ratio * train_freq))``.

HER parameters are sampled only when the entry uses ``HerReplayBuffer``, graph parameters
only when its policy is a :class:`~sb3_blocks.models.GraphSACPolicy` or its
``features_extractor_class`` is a :class:`~sb3_blocks.models.GraphFeaturesExtractor`.

A space file (YAML, ``python -m sb3_blocks.tune --space FILE``) changes the default space
by name: a list is a categorical choice, a mapping ``{low, high, log}`` a float range,
``null`` removes the parameter (the configured value is kept)::

    batch_size: [256, 512, 1024, 2048]
    learning_rate: {low: 3.0e-4, high: 1.0e-3, log: true}
    pooling: null
"""

from __future__ import annotations

import copy
import dataclasses
import os
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import yaml

from sb3_blocks.training.config import ConfigError

#: Parameters of the algorithm itself (every off-policy algorithm here).
ALGO_PARAMS = ("learning_rate", "gamma", "tau", "batch_size", "train_freq", "gradient_ratio")
#: Parameters of ``HerReplayBuffer`` (``replay_buffer_kwargs``).
HER_PARAMS = ("n_sampled_goal", "goal_selection_strategy")
#: Parameters of the graph network (``policy_kwargs["features_extractor_kwargs"]``).
GRAPH_PARAMS = ("embed_dim", "heads", "n_rounds", "layer_norm", "pooling", "normalize_input")
PARAMS = ALGO_PARAMS + HER_PARAMS + GRAPH_PARAMS

Choice = Union[None, bool, int, float, str]


@dataclasses.dataclass(frozen=True)
class FloatRange:
    """A float parameter drawn from ``[low, high]`` (log-uniform with ``log``).

    :param low: smallest value
    :param high: largest value
    :param log: sample the logarithm uniformly
    :raises ConfigError: if ``low > high`` or ``log`` with ``low <= 0``
    """

    low: float
    high: float
    log: bool = False

    def __post_init__(self) -> None:
        if not self.low <= self.high:
            raise ConfigError(f"float range needs low <= high, got low={self.low} high={self.high}")
        if self.log and self.low <= 0:
            raise ConfigError(f"a log-uniform range needs low > 0, got low={self.low}")


Dimension = Union[FloatRange, List[Choice]]

DEFAULT_SPACE: Dict[str, Dimension] = {
    "learning_rate": FloatRange(1e-4, 3e-3, log=True),
    "gamma": [0.9, 0.95, 0.98, 0.99],
    "tau": [0.005, 0.01, 0.02, 0.05, 0.08],
    "batch_size": [64, 128, 256, 512],
    "train_freq": [1, 2, 4, 8, 16],
    "gradient_ratio": [0.5, 1.0],
    "n_sampled_goal": [1, 2, 4, 8],
    "goal_selection_strategy": ["future", "final", "episode"],
    "embed_dim": [16, 32, 64],
    "heads": [1, 2, 4],
    "n_rounds": [1, 2, 3],
    "layer_norm": [True, False],
    "pooling": ["attention", "mean", "max", "sum"],
    "normalize_input": [True, False],
}

_POSITIVE_INT = ("batch_size", "train_freq", "n_sampled_goal", "embed_dim", "heads", "n_rounds")


@dataclasses.dataclass
class SearchSpace:
    """The parameters a trial samples and their ranges (see the module docstring).

    :param dimensions: parameter name -> :class:`FloatRange` or list of choices
    :raises ConfigError: for an unknown name, an empty or ill-typed choice list, or graph
        sizes that do not fit (``embed_dim`` not divisible by ``heads``)
    """

    dimensions: Dict[str, Dimension] = dataclasses.field(default_factory=lambda: copy.deepcopy(DEFAULT_SPACE))

    def __post_init__(self) -> None:
        for name, dim in self.dimensions.items():
            if name not in PARAMS:
                raise ConfigError(f"unknown search-space parameter {name!r}; valid: {', '.join(PARAMS)}")
            if isinstance(dim, FloatRange):
                continue
            if not isinstance(dim, list) or not dim:
                raise ConfigError(f"search-space parameter {name!r} needs a non-empty list of choices, got {dim!r}")
            for value in dim:
                if not isinstance(value, (bool, int, float, str)):
                    raise ConfigError(f"choice {value!r} of {name!r} must be a bool, number or string")
                if name in _POSITIVE_INT and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                    raise ConfigError(f"choice {value!r} of {name!r} must be a positive integer")
        embeds, heads = self.dimensions.get("embed_dim"), self.dimensions.get("heads")
        if isinstance(embeds, list) and isinstance(heads, list):
            bad = [(e, h) for e in embeds for h in heads if int(e) % int(h)]  # type: ignore[arg-type]
            if bad:
                raise ConfigError(
                    f"every embed_dim choice must be divisible by every heads choice (concatenated heads); "
                    f"{bad[0][0]} is not divisible by {bad[0][1]}"
                )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], base: Optional[Mapping[str, Dimension]] = None) -> SearchSpace:
        """``base`` (default :data:`DEFAULT_SPACE`) changed by ``data`` (the space-file format).

        :param data: parameter name -> list of choices, ``{low, high, log}`` or ``None``
        :param base: the space to change
        :raises ConfigError: for a malformed entry
        """
        dims: Dict[str, Dimension] = copy.deepcopy(dict(DEFAULT_SPACE if base is None else base))
        for name, value in data.items():
            if name not in PARAMS:
                raise ConfigError(f"unknown search-space parameter {name!r}; valid: {', '.join(PARAMS)}")
            if value is None:
                dims.pop(name, None)
            elif isinstance(value, Mapping):
                unknown = set(value) - {"low", "high", "log"}
                if unknown or not {"low", "high"} <= set(value):
                    raise ConfigError(
                        f"range of {name!r} must have keys low, high and optionally log; got {dict(value)}"
                    )
                try:
                    dims[name] = FloatRange(float(value["low"]), float(value["high"]), bool(value.get("log", False)))
                except (TypeError, ValueError) as error:
                    raise ConfigError(f"range of {name!r} must hold numbers: {error}") from error
            elif isinstance(value, (list, tuple)):
                dims[name] = list(value)
            else:
                dims[name] = [value]
        return cls(dims)

    @classmethod
    def from_file(cls, path: str) -> SearchSpace:
        """Read a space file (YAML; see the module docstring).

        :param path: the file
        :raises ConfigError: if it is missing, malformed or not a mapping
        """
        if not os.path.isfile(path):
            raise ConfigError(f"search-space file not found: {path}")
        try:
            with open(path) as file:
                data = yaml.safe_load(file) or {}
        except yaml.YAMLError as error:
            raise ConfigError(f"malformed YAML in search-space file {path}: {str(error).splitlines()[0]}") from error
        if not isinstance(data, dict):
            raise ConfigError(f"search-space file {path} must map parameter names to choices or ranges")
        return cls.from_mapping(data)

    def to_dict(self) -> Dict[str, Any]:
        """The space in the space-file format (for logs and study attributes); every known
        parameter appears, ``None`` for those not sampled."""
        out: Dict[str, Any] = {}
        for name in PARAMS:
            dim = self.dimensions.get(name)
            out[name] = dataclasses.asdict(dim) if isinstance(dim, FloatRange) else None if dim is None else list(dim)
        return out


# ----------------------------------------------------------------- the entry
def _is_subclass(value: Any, class_name: str) -> bool:
    return isinstance(value, type) and any(c.__name__ == class_name for c in value.__mro__)


def uses_her(entry: Mapping[str, Any]) -> bool:
    """Whether a resolved entry uses ``HerReplayBuffer``.

    :param entry: hyperparameters after :func:`sb3_blocks.training.config.resolve`
    """
    return _is_subclass(entry.get("replay_buffer_class"), "HerReplayBuffer")


def uses_graph(entry: Mapping[str, Any]) -> bool:
    """Whether a resolved entry's policy runs our graph network.

    :param entry: hyperparameters after :func:`sb3_blocks.training.config.resolve`
    """
    policy_kwargs = entry.get("policy_kwargs") or {}
    return _is_subclass(entry.get("policy"), "GraphSACPolicy") or _is_subclass(
        policy_kwargs.get("features_extractor_class"), "GraphFeaturesExtractor"
    )


def active_params(space: SearchSpace, entry: Mapping[str, Any]) -> List[str]:
    """The names of ``space`` that apply to ``entry`` (HER and graph ones only where used).

    :param space: the search space
    :param entry: the resolved configuration entry
    """
    names = [n for n in ALGO_PARAMS if n in space.dimensions]
    if uses_her(entry):
        names += [n for n in HER_PARAMS if n in space.dimensions]
    if uses_graph(entry):
        accepted = graph_params_for(entry)
        names += [n for n in GRAPH_PARAMS if n in space.dimensions and n in accepted]
    return names


def graph_params_for(entry: Mapping[str, Any]) -> Sequence[str]:
    """The graph parameters that the entry's network takes (e.g. no ``heads`` for a
    DeepSet, no ``pooling`` for a graph network that reads out its global vector).

    :param entry: the resolved configuration entry
    """
    from sb3_blocks.models import GraphFeaturesExtractor

    extractor = dict((entry.get("policy_kwargs") or {}).get("features_extractor_kwargs") or {})
    network = extractor.get("network", "gatv2")
    # The extractor says which keywords the core takes (normalize_input: every core).
    kept, _ = GraphFeaturesExtractor.keywords_for(network, dict.fromkeys(GRAPH_PARAMS))
    accepted = [n for n in GRAPH_PARAMS if n in kept]
    if network == "graph_network" and extractor.get("readout", "global") == "global":
        accepted = [n for n in accepted if n != "pooling"]
    return accepted


def sample(trial: Any, space: SearchSpace, entry: Mapping[str, Any]) -> Dict[str, Any]:
    """Draw the trial's parameters (``trial.params``); :func:`apply` makes hyperparameters of them.

    :param trial: an :class:`optuna.trial.Trial`
    :param space: what to sample
    :param entry: the resolved configuration entry (decides whether HER / graph apply)
    :return: parameter name -> value
    """
    params: Dict[str, Any] = {}
    for name in active_params(space, entry):
        dim = space.dimensions[name]
        if isinstance(dim, FloatRange):
            params[name] = trial.suggest_float(name, dim.low, dim.high, log=dim.log)
        else:
            params[name] = trial.suggest_categorical(name, dim)
    return params


def apply(params: Mapping[str, Any], entry: Mapping[str, Any]) -> Dict[str, Any]:
    """``entry`` with the parameters merged in (a deep copy; ``entry`` is not changed).

    :param params: parameters as :func:`sample` returns them (or ``trial.params``)
    :param entry: the resolved configuration entry
    :return: the hyperparameters of the trial
    :raises ConfigError: for a parameter name this module does not know
    """
    unknown = sorted(set(params) - set(PARAMS))
    if unknown:
        raise ConfigError(f"unknown trial parameter(s) {unknown}; valid: {', '.join(PARAMS)}")
    out = copy.deepcopy(dict(entry))
    for name in ("learning_rate", "gamma", "tau", "batch_size"):
        if name in params:
            out[name] = params[name]
    if "train_freq" in params:
        out["train_freq"] = int(params["train_freq"])
    if "gradient_ratio" in params:
        train_freq = out.get("train_freq", 1)
        freq = train_freq[0] if isinstance(train_freq, (list, tuple)) else train_freq
        out["gradient_steps"] = max(1, round(float(params["gradient_ratio"]) * int(freq)))
    her = {k: params[k] for k in HER_PARAMS if k in params}
    if her:
        out["replay_buffer_kwargs"] = {**(out.get("replay_buffer_kwargs") or {}), **her}
    graph = {k: params[k] for k in GRAPH_PARAMS if k in params}
    if graph:
        policy_kwargs = dict(out.get("policy_kwargs") or {})
        policy_kwargs["features_extractor_kwargs"] = {**(policy_kwargs.get("features_extractor_kwargs") or {}), **graph}
        if policy_kwargs.get("critic_graph_kwargs") is not None:
            policy_kwargs["critic_graph_kwargs"] = {**policy_kwargs["critic_graph_kwargs"], **graph}
        out["policy_kwargs"] = policy_kwargs
    return out


def changed_keys(params: Mapping[str, Any]) -> Sequence[str]:
    """The hyperparameter keys that :func:`apply` sets for these parameters.

    :param params: trial parameters
    """
    keys: List[str] = [n for n in ("learning_rate", "gamma", "tau", "batch_size", "train_freq") if n in params]
    if "gradient_ratio" in params:
        keys.append("gradient_steps")
    if any(k in params for k in HER_PARAMS):
        keys.append("replay_buffer_kwargs")
    if any(k in params for k in GRAPH_PARAMS):
        keys.append("policy_kwargs")
    return keys
