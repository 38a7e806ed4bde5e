r"""The relational features extractor: a FetchBlockConstruction observation -> block graph ->
graph network (:mod:`sb3_blocks.models.registry`) -> one pooled vector, for any SB3 algorithm."""

from __future__ import annotations

import inspect
from typing import Any, Dict, Mapping, Tuple, Type, Union

from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import Tensor, nn

from sb3_blocks.models.graph import NODE_DIM, BlockGraph
from sb3_blocks.models.layers import check_choice, check_positive
from sb3_blocks.models.registry import NETWORKS, make_graph_network
from sb3_blocks.models.relational import network_kwargs


class GraphFeaturesExtractor(BaseFeaturesExtractor):
    r"""Relational features extractor for FetchBlockConstruction observations (any SB3 algorithm).

    Builds one node per block, :math:`X_i = [\text{robot} \| \text{block}_i \| \text{goal}_i]`
    (28 values; the gripper slot of ``desired_goal`` is dropped), runs
    :class:`DenseGraphNetwork` on the complete graph of each sample and returns the pooled
    ``embed_dim`` vector.  ``N`` is read from the spaces; padded observations (``block_mask``)
    mask their padded nodes out of attention and pooling.  The parameters do not depend on
    ``N``: a state dict fits every number of blocks.

    Use it with any algorithm::

        SAC("MultiInputPolicy", env, policy_kwargs=dict(
            features_extractor_class=GraphFeaturesExtractor,
            features_extractor_kwargs=dict(embed_dim=64)))

    :param observation_space: the Dict space of a FetchBlockConstruction env
    :param embed_dim: input embedding, message-passing and output size (Table 2: 64)
    :param n_rounds: message-passing rounds (3)
    :param heads: GATv2 attention heads per round (4)
    :param concat: concatenate the heads (``embed_dim / heads`` channels each) or average them
    :param shared_rounds: share one layer's weights across rounds (False: unshared)
    :param layer_norm: LayerNorm after every round (True)
    :param pooling: ``"attention"`` (self-attention pooling, default), ``"mean"``, ``"max"``, ``"sum"``
    :param activation_fn: activation class (``nn.LeakyReLU``)
    :param negative_slope: LeakyReLU slope inside the GATv2 attention (0.2)
    :param backend: ``"dense"`` (default, fast) or ``"pyg"`` (torch-geometric layers)
    :param residual: add each round's input to its output: ``False`` (Table 2), ``True`` or
        ``"gated"`` (see :class:`DenseGraphNetwork`)
    :param network: the message-passing core: ``"gatv2"`` (default, the network above),
        or, for ablations (:mod:`sb3_blocks.models.relational`), ``"deepset"`` (no
        interaction), ``"mhsa"`` (multi-head dot-product self-attention), ``"graph_network"``
        (full GN block: edge, node and global updates) or ``"mlp"`` (flat MLP for the fixed
        ``N`` of the space: neither permutation invariant nor N-independent).  The arguments
        above apply where they make sense (``heads`` to ``"mhsa"``, ``n_rounds`` to all but
        ``"mlp"``, ...); one that does not apply must keep its default
    :param network_kwargs: further arguments of the selected network: ``rho_layers``
        (deepset), ``ff_dim`` (mhsa), ``readout`` (graph_network: ``"global"`` or
        ``"nodes"``), ``mlp_layers`` (mlp)
    :param normalize_input: standardise the node features with running statistics gathered
        in training mode (:class:`~sb3_blocks.models.graph.RunningNormalizer`, shared by all
        nodes); off by default, as Table 2 ("Input normalization: None")
    :raises ValueError: if ``observation_space`` is not a FetchBlockConstruction Dict space,
        for an unknown ``network`` or an argument the network does not take

    Shapes:
        - **input:** dict of ``observation (B, 10 + 15 M)``, ``achieved_goal (B, 3 M + 3)``,
          ``desired_goal (B, 3 M + 3)``, optionally ``block_mask (B, M)``
        - **output:** ``(B, embed_dim)``
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        embed_dim: int = 64,
        n_rounds: int = 3,
        heads: int = 4,
        concat: bool = True,
        shared_rounds: bool = False,
        layer_norm: bool = True,
        pooling: str = "attention",
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        negative_slope: float = 0.2,
        backend: str = "dense",
        network: str = "gatv2",
        normalize_input: bool = False,
        residual: Union[bool, str] = False,
        **network_kwargs: Any,
    ) -> None:
        graph = BlockGraph(observation_space, normalize=normalize_input)  # validates the space first
        super().__init__(observation_space, features_dim=check_positive("embed_dim", embed_dim))
        self.graph = graph
        self.backend = backend
        self.network = check_choice("network", network, NETWORKS)
        if "n_nodes" in network_kwargs or "n_ensemble" in network_kwargs:
            raise ValueError("n_nodes is read from the observation space and n_ensemble is 1; do not pass them")
        if network != "gatv2":
            network_kwargs = dict(network_kwargs, network=network, n_nodes=graph.n_slots)
        self.gnn = make_graph_network(
            NODE_DIM,
            backend,
            **network_kwargs,
            embed_dim=embed_dim,
            n_rounds=n_rounds,
            heads=heads,
            concat=concat,
            shared_rounds=shared_rounds,
            layer_norm=layer_norm,
            pooling=pooling,
            activation_fn=activation_fn,
            negative_slope=negative_slope,
            residual=residual,
        )

    @classmethod
    def keywords_for(cls, network: str, kwargs: Mapping[str, Any]) -> Tuple[Dict[str, Any], Dict[str, Any]]:
        """Split extractor keyword arguments for a switch of the core to ``network``.

        :param network: one of :data:`~sb3_blocks.models.registry.NETWORKS`
        :param kwargs: ``features_extractor_kwargs`` written for any core
        :return: ``(kept, dropped)``: the arguments ``network`` takes, with ``network`` set,
            and those it does not (e.g. GATv2's ``heads`` for ``"deepset"``)
        :raises ValueError: for an unknown ``network``
        """
        check_choice("network", network, NETWORKS)
        signature = inspect.signature(cls.__init__).parameters
        own = {name for name, p in signature.items() if p.kind is p.POSITIONAL_OR_KEYWORD} - {
            "self",
            "observation_space",
        }
        accepted = set(network_kwargs(network)) | (own - set(network_kwargs("gatv2")))
        dropped = {key: value for key, value in kwargs.items() if key not in accepted}
        kept = {key: value for key, value in kwargs.items() if key not in dropped}
        kept["network"] = network
        return kept, dropped

    def forward(self, observations: Dict[str, Tensor]) -> Tensor:  # type: ignore[override]
        nodes, mask = self.graph(observations)
        return self.gnn(nodes, mask)[0]


__all__ = ["GraphFeaturesExtractor"]
