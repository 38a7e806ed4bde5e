"""Graph networks by name: ``network=`` (the message-passing core) and ``backend=``.

``"gatv2"`` is :class:`~sb3_blocks.models.gatv2.DenseGraphNetwork` (``backend="dense"``) or
:class:`~sb3_blocks.models.pyg.PyGGraphNetwork` (``"pyg"``); the others are the ablations
of :mod:`sb3_blocks.models.relational`.  The extractor, the critics and the relational
ablations all build their networks here.
"""

from __future__ import annotations

from typing import Any, Optional

from torch import nn

from sb3_blocks.models.gatv2 import DenseGraphNetwork
from sb3_blocks.models.layers import check_choice
from sb3_blocks.models.pyg import PyGGraphNetwork
from sb3_blocks.models.relational import make_relational_network, network_kwargs

BACKENDS = ("dense", "pyg")
#: Message-passing cores selectable by name (``network=``): GATv2 and the ablations of
#: :mod:`sb3_blocks.models.relational`.
NETWORKS = ("gatv2", "deepset", "mhsa", "graph_network", "mlp")


def make_graph_network(
    in_channels: int, backend: str = "dense", network: str = "gatv2", n_nodes: Optional[int] = None, **kwargs: Any
) -> nn.Module:
    """A graph network by name.

    ``network="gatv2"`` (default): a :class:`DenseGraphNetwork` (``backend="dense"``) or
    :class:`PyGGraphNetwork` (``"pyg"``).  ``"deepset"``, ``"mhsa"``, ``"graph_network"``,
    ``"mlp"``: the networks of :mod:`sb3_blocks.models.relational` (dense only; see
    :func:`~sb3_blocks.models.relational.make_relational_network` for their keyword
    arguments).  ``n_nodes`` (the fixed number of node slots) is used only by ``"mlp"``.
    """
    check_choice("network", network, NETWORKS)
    if network != "gatv2":
        if check_choice("backend", backend, BACKENDS) != "dense":
            raise ValueError(f"backend={backend!r} exists only for network='gatv2'; network={network!r} is dense")
        return make_relational_network(network, in_channels, n_nodes=n_nodes, **kwargs)
    unknown = sorted(set(kwargs) - set(network_kwargs("gatv2")) - {"n_ensemble"})
    if unknown:
        raise ValueError(
            f"unknown keyword argument(s) {unknown} for network='gatv2'; valid: {', '.join(network_kwargs('gatv2'))}"
        )
    cls = {"dense": DenseGraphNetwork, "pyg": PyGGraphNetwork}[check_choice("backend", backend, BACKENDS)]
    return cls(in_channels, **kwargs)


__all__ = ["BACKENDS", "NETWORKS", "make_graph_network"]
