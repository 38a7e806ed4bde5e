r"""Graph-aware SAC policy: relational actor and critics for FetchBlockConstruction.

* **Actor**: SB3's SAC :class:`~stable_baselines3.sac.policies.Actor` on a
  :class:`~sb3_blocks.models.extractors.GraphFeaturesExtractor`:
  nodes :math:`X_i` -> graph network -> pooled 64-d vector -> MLP ``[64, 64, 64]`` ->
  squashed Gaussian.  Xavier initialisation everywhere; the mean and log-std heads are
  scaled down (``head_init_gain``) so that the initial policy has a mean near 0 and a
  log-std near 0 (unit variance, section 7.2.1).
* **Critics** (:class:`GraphContinuousCritic`): the action enters every node,
  :math:`[X_i \| a]`, *before* message passing; each of the ``n_critics`` critics has its own
  graph network and MLP head to :math:`Q(s, a)`.  With the dense backend the critics run as
  one batched pass over stacked weights (``fuse_critics=True``; their parameters stay
  independent).  The target critics are made and updated by SB3's own ``SACPolicy._build``
  and ``SAC.train``.

Usage::

    import sb3_blocks
    from stable_baselines3 import SAC, HerReplayBuffer
    from sb3_blocks.models import GraphSACPolicy, GraphSAC

    model = SAC(GraphSACPolicy, env, replay_buffer_class=HerReplayBuffer)
    # or by a short name, with this package's SAC subclass and its leaner gradient step
    # (sb3_blocks.models.sac; SB3's own aliases are untouched):
    model = GraphSAC("GraphPolicy", env, replay_buffer_class=HerReplayBuffer)
    # saved models load with the plain SB3 class as well, once sb3_blocks is importable:
    model = SAC.load("model.zip")
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple, Type, Union, cast

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim, preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import Tensor, nn

from sb3_blocks.models.extractors import GraphFeaturesExtractor
from sb3_blocks.models.gatv2 import DenseGraphNetwork
from sb3_blocks.models.graph import BlockGraph
from sb3_blocks.models.layers import EnsembleLinear, xavier_uniform_
from sb3_blocks.models.pyg import PyGGraphNetwork
from sb3_blocks.models.registry import make_graph_network
from sb3_blocks.models.relational import RELATIONAL_NETWORKS

#: Keyword arguments of the graph networks (those of :class:`GraphFeaturesExtractor`).
GRAPH_KWARGS = (
    "embed_dim",
    "n_rounds",
    "heads",
    "concat",
    "shared_rounds",
    "layer_norm",
    "pooling",
    "activation_fn",
    "negative_slope",
    "backend",
    "residual",
    # The network selector and the arguments of the relational ablations (sb3_blocks.models.relational).
    "network",
    "rho_layers",
    "ff_dim",
    "readout",
    "mlp_layers",
    # Not a network argument: the node normaliser of the BlockGraph in front of the network.
    "normalize_input",
)


class GraphQNetwork(nn.Module):
    r"""``K`` independent Q networks: graph network on :math:`[X_i \| a]`, then an MLP to
    ``n_outputs`` values (one Q value, or e.g. the quantiles of a TQC critic).

    :param in_channels: node size (28 + action size)
    :param net_arch: hidden sizes of the MLP head after pooling
    :param activation_fn: activation class of the MLP head
    :param n_ensemble: number of critics ``K`` run together (dense backend only)
    :param graph_kwargs: keyword arguments of the graph network (see :data:`GRAPH_KWARGS`;
        ``network`` selects the core)
    :param n_nodes: the fixed number of node slots (needed by ``network="mlp"`` only)
    :param n_outputs: size of each network's output (1: a Q value)
    :raises ValueError: for ``n_outputs < 1``

    Shapes:
        - **input:** nodes ``(B, N, in_channels)``, mask ``(B, N)`` bool or ``None``
        - **output:** ``(K, B, n_outputs)``
    """

    def __init__(
        self,
        in_channels: int,
        net_arch: List[int],
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        n_ensemble: int = 1,
        graph_kwargs: Optional[Dict[str, Any]] = None,
        n_nodes: Optional[int] = None,
        n_outputs: int = 1,
    ) -> None:
        if n_outputs < 1:
            raise ValueError(f"GraphQNetwork needs n_outputs >= 1, got {n_outputs}")
        super().__init__()
        graph_kwargs = dict(graph_kwargs or {})
        backend = graph_kwargs.pop("backend", "dense")
        if graph_kwargs.get("network", "gatv2") != "gatv2":
            graph_kwargs["n_nodes"] = n_nodes
        self.gnn = make_graph_network(in_channels, backend, n_ensemble=n_ensemble, **graph_kwargs)
        sizes = [cast(int, self.gnn.embed_dim), *net_arch]
        layers: List[nn.Module] = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            layers += [EnsembleLinear(fan_in, fan_out, n_ensemble), activation_fn()]
        layers.append(EnsembleLinear(sizes[-1], n_outputs, n_ensemble))
        self.head = nn.Sequential(*layers)

    def forward(self, nodes: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        return self.head(self.gnn(nodes, mask))


class GraphContinuousCritic(BaseModel):
    r"""``n_critics`` graph critics :math:`Q_k(s, a)`, the action in every node.

    A drop-in for SB3's ``ContinuousCritic`` (same ``forward`` / ``q1_forward`` outputs).

    :param observation_space: the Dict space of a FetchBlockConstruction env
    :param action_space: the Box action space
    :param net_arch: hidden sizes of each critic's MLP head after pooling
    :param activation_fn: activation class of the MLP heads
    :param normalize_images: unused (no images), kept for SB3's signature
    :param n_critics: number of critics
    :param share_features_extractor: must be False: the action enters the graph, so there
        are no action-free features to share with the actor
    :param graph_kwargs: keyword arguments of the graph networks (see :data:`GRAPH_KWARGS`;
        ``normalize_input`` goes to the critics' :class:`~sb3_blocks.models.graph.BlockGraph`)
    :param fuse_critics: run the critics as one batched network with stacked (independent)
        weights; only with the dense backend, ignored with ``backend="pyg"``
    :param n_outputs: values per critic (1: a Q value; ``n_quantiles`` for TQC's critics)
    :raises ValueError: for ``share_features_extractor=True``, ``n_outputs < 1`` or a space
        that is not a FetchBlockConstruction Dict

    Shapes:
        - **input:** an observation dict (see :class:`GraphFeaturesExtractor`), actions ``(B, A)``
        - **output:** a tuple of ``n_critics`` tensors ``(B, n_outputs)``
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: List[int],
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        graph_kwargs: Optional[Dict[str, Any]] = None,
        fuse_critics: bool = True,
        n_outputs: int = 1,
    ) -> None:
        if share_features_extractor:
            raise ValueError(
                "GraphContinuousCritic cannot share the actor's features extractor: the action is part "
                "of every critic node; use share_features_extractor=False"
            )
        super().__init__(observation_space, action_space, features_extractor=None, normalize_images=normalize_images)
        self.graph_kwargs = dict(graph_kwargs or {})
        normalize = bool(self.graph_kwargs.pop("normalize_input", False))
        self.graph = BlockGraph(observation_space, get_action_dim(action_space), normalize=normalize)
        self.share_features_extractor = False
        self.n_critics = int(n_critics)
        self.fused = bool(fuse_critics) and self.graph_kwargs.get("backend", "dense") == "dense"
        self.n_outputs = int(n_outputs)
        node_dim = self.graph.node_dim
        if self.fused:
            self.q_net = GraphQNetwork(
                node_dim,
                net_arch,
                activation_fn,
                self.n_critics,
                self.graph_kwargs,
                n_nodes=self.graph.n_slots,
                n_outputs=self.n_outputs,
            )
            self.q_networks: List[nn.Module] = []
        else:
            self.q_networks = []
            for idx in range(self.n_critics):
                q_net = GraphQNetwork(
                    node_dim,
                    net_arch,
                    activation_fn,
                    1,
                    self.graph_kwargs,
                    n_nodes=self.graph.n_slots,
                    n_outputs=self.n_outputs,
                )
                self.add_module(f"qf{idx}", q_net)
                self.q_networks.append(q_net)

    def _nodes(self, obs: PyTorchObs, actions: Tensor) -> Tuple[Tensor, Optional[Tensor]]:
        preprocessed = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        assert isinstance(preprocessed, dict)
        return self.graph(preprocessed, actions)

    def forward(self, obs: PyTorchObs, actions: Tensor) -> Tuple[Tensor, ...]:
        nodes, mask = self._nodes(obs, actions)
        if self.fused:
            return tuple(self.q_net(nodes, mask).unbind(0))
        return tuple(q_net(nodes, mask)[0] for q_net in self.q_networks)

    def q1_forward(self, obs: PyTorchObs, actions: Tensor) -> Tensor:
        """The first critic's output only (``(B, n_outputs)``), as SB3's ``ContinuousCritic.q1_forward``."""
        nodes, mask = self._nodes(obs, actions)
        if self.fused:
            return self.q_net(nodes, mask)[0]
        return self.q_networks[0](nodes, mask)[0]


#: torch has fused (single-kernel) Adam / AdamW steps on CPU as well as CUDA from 2.4 on.
FUSED_ADAM = tuple(int(v) for v in torch.__version__.split("+")[0].split(".")[:2]) >= (2, 4)


def default_optimizer_kwargs(
    optimizer_class: Type[torch.optim.Optimizer], optimizer_kwargs: Optional[Dict[str, Any]]
) -> Dict[str, Any]:
    """``optimizer_kwargs`` with ``fused=True`` added for Adam and AdamW when the caller set
    neither ``fused`` nor ``foreach`` and torch has fused CPU kernels (>= 2.4).

    PyTorch's CPU default is one small update per parameter tensor, and the graph networks
    have many small tensors: the fused step makes a SAC gradient step ~15% faster here
    (``benchmarks/bench_policy.py``, variant ``graph-adam``).  The result is the same
    update up to float rounding; pass ``fused=False`` (or ``foreach=...``) to opt out.

    :param optimizer_class: the policy's optimizer class
    :param optimizer_kwargs: the caller's keyword arguments (``None``: none)
    :return: a new dict; the caller's is not modified
    """
    kwargs = dict(optimizer_kwargs or {})
    adam = isinstance(optimizer_class, type) and issubclass(optimizer_class, (torch.optim.Adam, torch.optim.AdamW))
    if adam and FUSED_ADAM and "fused" not in kwargs and "foreach" not in kwargs:
        kwargs["fused"] = True
    return kwargs


class GraphSACPolicy(SACPolicy):
    r"""SAC policy with a relational actor and relational critics (seed 000, Table 2).

    Accepts every argument of SB3's :class:`~stable_baselines3.sac.policies.SACPolicy`, with
    graph defaults, plus the graph ones below.  The graph network's settings are
    ``features_extractor_kwargs`` (those of :class:`GraphFeaturesExtractor`: ``embed_dim``,
    ``n_rounds``, ``heads``, ``concat``, ``shared_rounds``, ``layer_norm``, ``pooling``,
    ``activation_fn``, ``negative_slope``, ``backend``, and ``network`` with its own
    arguments: ``"gatv2"`` (default), ``"deepset"``, ``"mhsa"``, ``"graph_network"`` or
    ``"mlp"``, see :mod:`sb3_blocks.models.relational`, and ``normalize_input``, the running
    standardisation of the nodes); the critics use the same unless
    ``critic_graph_kwargs`` is given, e.g.
    ``policy_kwargs=dict(features_extractor_kwargs=dict(network="deepset"))``.

    :param observation_space: the Dict space of a FetchBlockConstruction env (any ``N``,
        padded or not)
    :param action_space: the Box action space
    :param lr_schedule: learning-rate schedule
    :param net_arch: hidden sizes of the MLPs after pooling, a list for both or
        ``dict(pi=[...], qf=[...])`` (default ``[64, 64, 64]``)
    :param activation_fn: activation of those MLPs (``nn.LeakyReLU``)
    :param use_sde: gSDE exploration (as SB3)
    :param log_std_init: initial log-std with gSDE (as SB3)
    :param use_expln: as SB3
    :param clip_mean: as SB3
    :param features_extractor_class: the actor's extractor (:class:`GraphFeaturesExtractor`)
    :param features_extractor_kwargs: its keyword arguments
    :param normalize_images: unused (no images)
    :param optimizer_class: optimizer (Adam)
    :param optimizer_kwargs: optimizer keyword arguments; for Adam / AdamW without
        ``fused`` or ``foreach``, ``fused=True`` is added (see :func:`default_optimizer_kwargs`)
    :param n_critics: number of critics (2), each its own network
    :param share_features_extractor: must be False (see :class:`GraphContinuousCritic`)
    :param critic_graph_kwargs: graph-network keyword arguments of the critics (default: the
        graph entries of ``features_extractor_kwargs``)
    :param fuse_critics: evaluate the critics in one batched pass (dense backend)
    :param head_init_gain: Xavier gain of the actor's mean and log-std layers (0.01: initial
        mean ~ 0, log-std ~ 0)
    :param compile_networks: ``torch.compile`` the graph networks (``nn.Module.compile``, the
        state dict is unchanged).  Costs tens of seconds of compilation at the first calls of
        each batch size; see ``benchmarks/bench_policy.py`` for when it pays
    :raises ValueError: for ``share_features_extractor=True`` or a space that is not a
        FetchBlockConstruction Dict
    """

    critic: GraphContinuousCritic  # type: ignore[assignment]
    critic_target: GraphContinuousCritic  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: Optional[Union[List[int], Dict[str, List[int]]]] = None,
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        features_extractor_class: Type[BaseFeaturesExtractor] = GraphFeaturesExtractor,
        features_extractor_kwargs: Optional[Dict[str, Any]] = None,
        normalize_images: bool = True,
        optimizer_class: Type[torch.optim.Optimizer] = torch.optim.Adam,
        optimizer_kwargs: Optional[Dict[str, Any]] = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        critic_graph_kwargs: Optional[Dict[str, Any]] = None,
        fuse_critics: bool = True,
        head_init_gain: float = 0.01,
        compile_networks: bool = False,
    ) -> None:
        if share_features_extractor:
            raise ValueError(
                "GraphSACPolicy needs share_features_extractor=False: its critics put the action into "
                "every node, so they cannot reuse the actor's features"
            )
        if critic_graph_kwargs is None:
            source = features_extractor_kwargs or {}
            critic_graph_kwargs = {key: value for key, value in source.items() if key in GRAPH_KWARGS}
        unknown = sorted(set(critic_graph_kwargs) - set(GRAPH_KWARGS))
        if unknown:
            raise ValueError(f"unknown critic_graph_kwargs {unknown}; valid keys: {', '.join(GRAPH_KWARGS)}")
        # Set before SACPolicy.__init__, which builds the networks (make_actor / make_critic).
        self.critic_graph_kwargs = dict(critic_graph_kwargs)
        self.fuse_critics = bool(fuse_critics)
        self.head_init_gain = float(head_init_gain)
        self.compile_networks = bool(compile_networks)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[64, 64, 64] if net_arch is None else net_arch,
            activation_fn=activation_fn,
            use_sde=use_sde,
            log_std_init=log_std_init,
            use_expln=use_expln,
            clip_mean=clip_mean,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=default_optimizer_kwargs(optimizer_class, optimizer_kwargs),
            n_critics=n_critics,
            share_features_extractor=False,
        )

    def _get_constructor_parameters(self) -> Dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            critic_graph_kwargs=self.critic_graph_kwargs,
            fuse_critics=self.fuse_critics,
            head_init_gain=self.head_init_gain,
            compile_networks=self.compile_networks,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        """SB3's ``SACPolicy.set_training_mode``: the actor and the critics to training
        (``True``) or evaluation mode, the target critics left in evaluation mode.

        The same flags, set in one loop over a cached list of the actor's and critics'
        modules instead of ``nn.Module.train``'s recursion (SB3 calls this twice per
        environment step while training: ~0.2 ms each with the graph networks' ~90
        modules).  The cache is rebuilt when ``actor`` or ``critic`` is replaced; a module
        with its own ``train`` method makes it fall back to the recursion.

        :param mode: ``True`` for training mode
        """
        cache = self.__dict__.get("_mode_cache")
        if cache is None or cache[0] is not self.actor or cache[1] is not self.critic:
            modules = [*self.actor.modules(), *self.critic.modules()]
            plain = all(type(module).train is nn.Module.train for module in modules)
            cache = (self.actor, self.critic, modules if plain else None)
            self.__dict__["_mode_cache"] = cache
        if cache[2] is None:
            super().set_training_mode(mode)
            return
        for module in cache[2]:
            module.__dict__["training"] = mode
        self.__dict__["training"] = mode

    def _maybe_compile(self, module: nn.Module) -> None:
        if self.compile_networks:
            for child in module.modules():
                if isinstance(child, (DenseGraphNetwork, PyGGraphNetwork, *RELATIONAL_NETWORKS.values())):
                    child.compile()

    def make_actor(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> Actor:
        """SB3's actor, re-initialised: Xavier hidden layers, small Xavier mean/log-std heads."""
        actor = super().make_actor(features_extractor)
        with torch.no_grad():
            for module in actor.latent_pi.modules():
                if isinstance(module, nn.Linear):
                    xavier_uniform_(module.weight, module.in_features, module.out_features)
                    nn.init.zeros_(module.bias)
            for head in (actor.mu, actor.log_std):
                if isinstance(head, nn.Linear):  # with gSDE, log_std is a parameter set by SB3
                    xavier_uniform_(head.weight, head.in_features, head.out_features, self.head_init_gain)
                    nn.init.zeros_(head.bias)
        self._maybe_compile(actor)
        return actor

    def make_critic(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> GraphContinuousCritic:  # type: ignore[override]
        if features_extractor is not None:
            raise ValueError("GraphContinuousCritic builds its own graph networks; it takes no features extractor")
        critic = GraphContinuousCritic(
            **self.critic_kwargs,  # type: ignore[arg-type]
            graph_kwargs=self.critic_graph_kwargs,
            fuse_critics=self.fuse_critics,
        ).to(self.device)
        self._maybe_compile(critic)
        return critic


GraphPolicy = GraphSACPolicy

__all__ = [
    "FUSED_ADAM",
    "GRAPH_KWARGS",
    "GraphContinuousCritic",
    "GraphPolicy",
    "GraphQNetwork",
    "GraphSACPolicy",
    "default_optimizer_kwargs",
]
