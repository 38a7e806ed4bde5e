"""Graph networks by name: ``network=`` (the message-passing core) and ``backend=``.

The one place where network settings are checked.  Each network class owns its keyword
arguments (its ``__init__`` signature); :func:`network_keywords` reads them, and
:func:`make_graph_network` passes a setting to the class untouched or refuses it with a
one-line error naming the keywords that apply.  The extractor, the critics, the CLI's
``--network`` switch and the tuner's samplers all go through here.

``"gatv2"`` is :class:`~sb3_blocks.models.gatv2.DenseGraphNetwork` (``backend="dense"``) or
:class:`~sb3_blocks.models.pyg.PyGGraphNetwork` (``"pyg"``); the others are the ablations
of :mod:`sb3_blocks.models.relational`.
"""

from __future__ import annotations

import inspect
from typing import Any, Dict, Optional, Tuple, Type

from torch import nn

from sb3_blocks.models.gatv2 import DenseGraphNetwork
from sb3_blocks.models.layers import check_choice
from sb3_blocks.models.pyg import PyGGraphNetwork
from sb3_blocks.models.relational import DeepSetNetwork, GraphNetworkBlock, MLPNetwork, SelfAttentionNetwork

#: Message-passing cores selectable by name (``network=``) and their (dense) classes.
NETWORK_CLASSES: Dict[str, Type[nn.Module]] = {
    "gatv2": DenseGraphNetwork,
    "deepset": DeepSetNetwork,
    "mhsa": SelfAttentionNetwork,
    "graph_network": GraphNetworkBlock,
    "mlp": MLPNetwork,
}
NETWORKS = tuple(NETWORK_CLASSES)
#: Implementations of ``"gatv2"`` (the other cores are dense only).
BACKEND_CLASSES: Dict[str, Type[nn.Module]] = {"dense": DenseGraphNetwork, "pyg": PyGGraphNetwork}
BACKENDS = tuple(BACKEND_CLASSES)
#: Constructor arguments that the callers provide, never a setting: the node size, the
#: number of node slots (read from the observation space) and the ensemble size.
PROVIDED = ("in_channels", "n_nodes", "n_ensemble")


def _signature_keywords(cls: Type[nn.Module]) -> Tuple[str, ...]:
    params = inspect.signature(cls.__init__).parameters
    return tuple(name for name in params if name != "self")


def network_keywords(network: str) -> Tuple[str, ...]:
    """The settings a core takes: its class's keyword arguments but :data:`PROVIDED`, and
    ``backend`` for ``"gatv2"``.

    :param network: one of :data:`NETWORKS`
    :raises ValueError: for an unknown ``network``
    """
    own = _signature_keywords(NETWORK_CLASSES[check_choice("network", network, NETWORKS)])
    names = tuple(name for name in own if name not in PROVIDED)
    return names + ("backend",) if network == "gatv2" else names


#: Every key a graph-network setting may have: ``network`` and the keywords of every core.
NETWORK_KEYWORDS: Tuple[str, ...] = tuple(
    dict.fromkeys(["network", *(name for net in NETWORKS for name in network_keywords(net))])
)


def check_network_keywords(network: str, kwargs: Dict[str, Any]) -> None:
    """Refuse a setting that ``network`` does not take, in one line that names what it takes.

    :param network: one of :data:`NETWORKS`
    :param kwargs: the settings (without ``network``)
    :raises ValueError: ``"heads=2 does not apply to network='deepset'; ..."`` for a setting
        of another core, ``"unknown keyword argument(s) [...]"`` for one of none
    """
    accepted = network_keywords(network)
    valid = ", ".join(accepted)
    for key, value in kwargs.items():
        if key not in accepted and key in network_keywords("gatv2"):
            raise ValueError(f"{key}={value!r} does not apply to network={network!r}; its keyword arguments: {valid}")
    unknown = sorted(key for key in kwargs if key not in accepted)
    if unknown:
        raise ValueError(f"unknown keyword argument(s) {unknown} for network={network!r}; valid: {valid}")


def make_graph_network(
    in_channels: int,
    backend: str = "dense",
    network: str = "gatv2",
    n_nodes: Optional[int] = None,
    n_ensemble: int = 1,
    **kwargs: Any,
) -> nn.Module:
    """A graph network by name, its settings passed to the class unchanged.

    :param in_channels: node size ``F``
    :param backend: ``"dense"`` (default) or ``"pyg"`` (``network="gatv2"`` only)
    :param network: one of :data:`NETWORKS`
    :param n_nodes: the fixed number of node slots; given to the cores that take it
        (``"mlp"``) and ignored by the others
    :param n_ensemble: number of independent copies ``K``
    :param kwargs: the core's settings (:func:`network_keywords`)
    :raises ValueError: for an unknown name or a setting the core does not take
    """
    check_choice("network", network, NETWORKS)
    check_choice("backend", backend, BACKENDS)
    if network != "gatv2" and backend != "dense":
        raise ValueError(f"backend={backend!r} exists only for network='gatv2'; network={network!r} is dense")
    check_network_keywords(network, kwargs)
    cls = BACKEND_CLASSES[backend] if network == "gatv2" else NETWORK_CLASSES[network]
    if "n_nodes" in _signature_keywords(cls):
        kwargs["n_nodes"] = n_nodes
    return cls(in_channels, n_ensemble=n_ensemble, **kwargs)


__all__ = [
    "BACKENDS",
    "BACKEND_CLASSES",
    "NETWORKS",
    "NETWORK_CLASSES",
    "NETWORK_KEYWORDS",
    "PROVIDED",
    "check_network_keywords",
    "make_graph_network",
    "network_keywords",
]
