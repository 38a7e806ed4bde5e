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

from typing import Any, Dict, Iterable, List, Optional, Tuple, Type, Union, cast

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim, preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import Tensor, nn

from sb3_blocks.models.extractors import GraphFeaturesExtractor
from sb3_blocks.models.graph import BlockGraph
from sb3_blocks.models.layers import EnsembleLinear, xavier_uniform_
from sb3_blocks.models.registry import BACKEND_CLASSES, NETWORK_CLASSES, NETWORK_KEYWORDS, make_graph_network

#: Keys of a graph-network setting (``critic_graph_kwargs``, and the entries of
#: ``features_extractor_kwargs`` that the critics copy): those of every core
#: (:data:`~sb3_blocks.models.registry.NETWORK_KEYWORDS`, read from the network classes) and
#: ``normalize_input``, the node normaliser of the BlockGraph in front of the network, and
#: ``ignore_velocities``, its zeroing of the velocity channels.
GRAPH_KWARGS = (*NETWORK_KEYWORDS, "normalize_input", "ignore_velocities")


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
        self.gnn = make_graph_network(in_channels, backend, n_nodes=n_nodes, n_ensemble=n_ensemble, **graph_kwargs)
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
        ``normalize_input`` and ``ignore_velocities`` go to the critics'
        :class:`~sb3_blocks.models.graph.BlockGraph`)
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
        velocities = bool(self.graph_kwargs.pop("ignore_velocities", False))
        self.graph = BlockGraph(
            observation_space, get_action_dim(action_space), normalize=normalize, ignore_velocities=velocities
        )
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


def xavier_reset(layers: Iterable[Union[nn.Module, torch.Tensor]], gain: float = 1.0) -> None:
    """Xavier-uniform weights (``gain``) and zero biases for every ``nn.Linear`` in ``layers``.

    :param layers: modules (or parameters, such as a gSDE log-std); all but ``nn.Linear`` are skipped
    :param gain: Xavier gain
    """
    with torch.no_grad():
        for layer in layers:
            if isinstance(layer, nn.Linear):
                xavier_uniform_(layer.weight, layer.in_features, layer.out_features, gain)
                nn.init.zeros_(layer.bias)


class GraphPolicyOptions:
    """The graph options of :class:`GraphSACPolicy`, :class:`~sb3_blocks.models.td3.GraphTD3Policy`
    and :class:`~sb3_blocks.models.tqc.GraphTQCPolicy`: critics' graph keyword arguments,
    fused critics, the actor's head gain and ``torch.compile``.

    A mixin, listed before the SB3 policy class: the policy's ``__init__`` passes its
    arguments through :meth:`_graph_init` to the SB3 ``__init__`` (which builds the
    networks), and the graph options are saved with the model.
    """

    critic_graph_kwargs: Dict[str, Any]
    fuse_critics: bool
    head_init_gain: float
    compile_networks: bool
    critic_kwargs: Dict[str, Any]
    device: torch.device

    def _set_graph_options(
        self,
        features_extractor_kwargs: Optional[Dict[str, Any]],
        critic_graph_kwargs: Optional[Dict[str, Any]],
        fuse_critics: bool,
        head_init_gain: float,
        compile_networks: bool,
        share_features_extractor: bool,
    ) -> None:
        """Check and store the graph options.

        :param features_extractor_kwargs: the actor's extractor arguments (the critics'
            default: their graph entries)
        :param critic_graph_kwargs: the critics' graph-network arguments, or None
        :param fuse_critics: evaluate the critics in one batched pass (dense backend)
        :param head_init_gain: Xavier gain of the actor's output layers
        :param compile_networks: ``torch.compile`` the graph networks
        :param share_features_extractor: must be False
        :raises ValueError: for ``share_features_extractor=True`` or a key of
            ``critic_graph_kwargs`` that is not in :data:`GRAPH_KWARGS`
        """
        name = type(self).__name__
        if share_features_extractor:
            raise ValueError(
                f"{name} needs share_features_extractor=False: its critics put the action into every "
                "node, so they cannot reuse the actor's features"
            )
        if critic_graph_kwargs is not None:
            wrong = [key for key in critic_graph_kwargs if key not in GRAPH_KWARGS]
            if wrong:
                raise ValueError(f"unknown critic_graph_kwargs {sorted(wrong)}; valid keys: {', '.join(GRAPH_KWARGS)}")
            chosen = dict(critic_graph_kwargs)
        else:
            chosen = {k: v for k, v in (features_extractor_kwargs or {}).items() if k in GRAPH_KWARGS}
        self.critic_graph_kwargs = chosen
        self.fuse_critics = bool(fuse_critics)
        self.head_init_gain = float(head_init_gain)
        self.compile_networks = bool(compile_networks)

    def _graph_init(self, arguments: Dict[str, Any]) -> Dict[str, Any]:
        """Store the graph options of a policy's ``__init__`` arguments; return the others, as
        keyword arguments of the SB3 policy's ``__init__``, with the graph defaults
        (``net_arch`` ``[64, 64, 64]``, fused Adam, no shared extractor).

        :param arguments: the policy ``__init__``'s ``locals()`` (``self`` and ``__class__``
            are dropped)
        :return: the SB3 policy's keyword arguments
        :raises ValueError: as :meth:`_set_graph_options`
        """
        kwargs = {k: v for k, v in arguments.items() if k not in ("self", "__class__")}
        self._set_graph_options(
            kwargs["features_extractor_kwargs"],
            kwargs.pop("critic_graph_kwargs"),
            kwargs.pop("fuse_critics"),
            kwargs.pop("head_init_gain"),
            kwargs.pop("compile_networks"),
            kwargs["share_features_extractor"],
        )
        if kwargs["net_arch"] is None:
            kwargs["net_arch"] = [64, 64, 64]
        kwargs["optimizer_kwargs"] = default_optimizer_kwargs(kwargs["optimizer_class"], kwargs["optimizer_kwargs"])
        return kwargs

    def _get_constructor_parameters(self) -> Dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        data.update(
            critic_graph_kwargs=self.critic_graph_kwargs,
            fuse_critics=self.fuse_critics,
            head_init_gain=self.head_init_gain,
            compile_networks=self.compile_networks,
        )
        return data

    def _compile_graph_networks(self, module: nn.Module) -> None:
        """``torch.compile`` the graph networks inside ``module`` when ``compile_networks`` is set."""
        if not self.compile_networks:
            return
        graph_classes = (*NETWORK_CLASSES.values(), *BACKEND_CLASSES.values())
        for child in module.modules():
            if isinstance(child, graph_classes):
                child.compile()

    def _graph_critic(
        self, features_extractor: Optional[BaseFeaturesExtractor], critic_class: Type[GraphContinuousCritic]
    ) -> GraphContinuousCritic:
        """A graph critic of ``critic_class`` from the SB3 policy's ``critic_kwargs``.

        :param features_extractor: must be None (the critics build their own graph networks)
        :param critic_class: :class:`GraphContinuousCritic` or a subclass
        :raises ValueError: for a features extractor
        """
        if features_extractor is not None:
            raise ValueError(f"{critic_class.__name__} builds its own graph networks; pass no features extractor")
        critic = critic_class(
            **self.critic_kwargs,
            graph_kwargs=self.critic_graph_kwargs,
            fuse_critics=self.fuse_critics,
        ).to(self.device)
        self._compile_graph_networks(critic)
        return critic


class GraphSACPolicy(GraphPolicyOptions, SACPolicy):
    r"""SAC policy with a relational actor and relational critics (Azize 2021, Table 2).

    Accepts every argument of SB3's :class:`~stable_baselines3.sac.policies.SACPolicy`, with
    graph defaults, plus the graph ones below.  The graph network's settings are
    ``features_extractor_kwargs`` (those of :class:`GraphFeaturesExtractor`: ``embed_dim``,
    ``n_rounds``, ``heads``, ``concat``, ``shared_rounds``, ``layer_norm``, ``pooling``,
    ``activation_fn``, ``negative_slope``, ``backend``, and ``network`` with its own
    arguments: ``"gatv2"`` (default), ``"deepset"``, ``"mhsa"``, ``"graph_network"`` or
    ``"mlp"``, see :mod:`sb3_blocks.models.relational`, ``normalize_input``, the running
    standardisation of the nodes, and ``ignore_velocities``, which zeroes their velocity
    channels); the critics use the same unless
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
        super().__init__(**self._graph_init(locals()))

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

    def make_actor(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> Actor:
        """SB3's actor, re-initialised: Xavier hidden layers, small Xavier mean/log-std heads."""
        actor = super().make_actor(features_extractor)
        xavier_reset(actor.latent_pi.modules())
        xavier_reset([actor.mu, actor.log_std], self.head_init_gain)  # with gSDE, log_std is a parameter: skipped
        self._compile_graph_networks(actor)
        return actor

    def make_critic(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> GraphContinuousCritic:  # type: ignore[override]
        return self._graph_critic(features_extractor, GraphContinuousCritic)


GraphPolicy = GraphSACPolicy

__all__ = [
    "FUSED_ADAM",
    "GRAPH_KWARGS",
    "GraphContinuousCritic",
    "GraphPolicy",
    "GraphPolicyOptions",
    "GraphQNetwork",
    "GraphSACPolicy",
    "default_optimizer_kwargs",
    "xavier_reset",
]
