r"""The relational features extractor: a FetchBlockConstruction observation -> block graph ->
graph network (:mod:`sb3_blocks.models.registry`) -> one pooled vector, for any SB3 algorithm."""

from __future__ import annotations

from typing import Any, Dict, Mapping, Tuple

from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import Tensor

from sb3_blocks.models.graph import NODE_DIM, BlockGraph
from sb3_blocks.models.layers import check_choice, check_positive
from sb3_blocks.models.registry import NETWORKS, make_graph_network, network_keywords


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
    :param network: the message-passing core: ``"gatv2"`` (default, the network above),
        or, for ablations (:mod:`sb3_blocks.models.relational`), ``"deepset"`` (no
        interaction), ``"mhsa"`` (multi-head dot-product self-attention), ``"graph_network"``
        (full GN block: edge, node and global updates) or ``"mlp"`` (flat MLP for the fixed
        ``N`` of the space: neither permutation invariant nor N-independent)
    :param network_kwargs: the core's own settings, passed to its class unchanged and
        checked there (:func:`~sb3_blocks.models.registry.network_keywords` lists them).
        GATv2's (:class:`~sb3_blocks.models.gatv2.DenseGraphNetwork`): ``n_rounds`` (3),
        ``heads`` (4), ``concat`` (True: the heads' ``embed_dim / heads`` channels
        concatenated), ``shared_rounds`` (False), ``layer_norm`` (True), ``pooling``
        (``"attention"``, or ``"mean"``, ``"max"``, ``"sum"``), ``activation_fn``
        (``nn.LeakyReLU``), ``negative_slope`` (0.2, inside the attention), ``residual``
        (False as in Table 2, True or ``"gated"``) and ``backend`` (``"dense"``, or
        ``"pyg"`` for torch-geometric layers).  The ablations take theirs, e.g.
        ``rho_layers`` (deepset), ``ff_dim`` (mhsa), ``readout`` (graph_network),
        ``mlp_layers`` (mlp); a GATv2 setting passed to a core without it is refused
    :param normalize_input: standardise the node features with running statistics gathered
        in training mode (:class:`~sb3_blocks.models.graph.RunningNormalizer`, shared by all
        nodes); off by default, as Table 2 ("Input normalization: None")
    :param ignore_velocities: the network sees no velocities (they are zeroed in every node,
        :class:`~sb3_blocks.models.graph.BlockGraph`): for a student imitating a teacher; off
        by default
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
        network: str = "gatv2",
        normalize_input: bool = False,
        ignore_velocities: bool = False,
        **network_kwargs: Any,
    ) -> None:
        # validates the space first
        graph = BlockGraph(observation_space, normalize=normalize_input, ignore_velocities=ignore_velocities)
        super().__init__(observation_space, features_dim=check_positive("embed_dim", embed_dim))
        self.graph = graph
        self.network = check_choice("network", network, NETWORKS)
        if "n_nodes" in network_kwargs or "n_ensemble" in network_kwargs:
            raise ValueError("n_nodes is read from the observation space and n_ensemble is 1; do not pass them")
        self.backend = network_kwargs.pop("backend", "dense")
        self.gnn = make_graph_network(
            NODE_DIM, self.backend, network, n_nodes=graph.n_slots, embed_dim=embed_dim, **network_kwargs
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
        accepted = set(network_keywords(network)) | {"network", "normalize_input", "ignore_velocities"}
        dropped = {key: value for key, value in kwargs.items() if key not in accepted}
        kept = {key: value for key, value in kwargs.items() if key not in dropped}
        kept["network"] = network
        return kept, dropped

    def forward(self, observations: Dict[str, Tensor]) -> Tensor:  # type: ignore[override]
        nodes, mask = self.graph(observations)
        return self.gnn(nodes, mask)[0]


__all__ = ["GraphFeaturesExtractor"]
