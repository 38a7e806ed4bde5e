r"""Graph-aware TQC policy (sb3-contrib): the SAC actor and quantile critics on graphs.

* **Actor**: sb3-contrib's TQC :class:`~sb3_contrib.tqc.policies.Actor` (a squashed
  Gaussian, as SAC's) on a :class:`~sb3_blocks.models.extractors.GraphFeaturesExtractor`,
  initialised as :class:`~sb3_blocks.models.policies.GraphSACPolicy`'s actor (Xavier, small
  mean / log-std heads).
* **Critics** (:class:`GraphQuantileCritic`): ``n_critics`` graph networks with the action in
  every node :math:`[X_i \| a]`, each with an MLP head to ``n_quantiles`` values (the
  quantiles of :math:`Z(s, a)`) in place of the single Q value.  Their ``forward`` returns
  ``(B, n_critics, n_quantiles)``, what ``TQC.train`` sorts and truncates.

Usage::

    from sb3_contrib import TQC
    from stable_baselines3 import HerReplayBuffer
    from sb3_blocks.models import GraphTQC, GraphTQCPolicy

    model = TQC(GraphTQCPolicy, env, replay_buffer_class=HerReplayBuffer)
    # or by the short name (TQC.policy_aliases itself is untouched):
    model = GraphTQC("GraphPolicy", env, replay_buffer_class=HerReplayBuffer)

**Critic warm-up** (``critic_warmup_steps``, default 0: off), as
:class:`~sb3_blocks.models.GraphSAC`'s: in the first ``critic_warmup_steps`` updates of a
model (``_n_updates`` below it) only the critics and their targets learn.  TQC's own
``train`` runs unchanged, with the steps of the actor's and the entropy coefficient's
optimizers skipped: their parameters and Adam moments keep their values (their losses are
still computed and logged).  It is meant for critics that start fresh under a trained actor,
e.g. ``train --algo tqc -i SAC_MODEL.zip --replay-buffer ...`` (the SAC model's actor; see
:func:`sb3_blocks.training.warm_start.start_from`).

Needs sb3-contrib (the ``tqc`` extra).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, ClassVar, Dict, Iterator, List, Optional, Sequence, Type, Union

import torch
from gymnasium import spaces
from sb3_contrib import TQC
from sb3_contrib.tqc.policies import Actor, TQCPolicy
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import Tensor, nn

from sb3_blocks.models.executed import ExecutedActionMixin
from sb3_blocks.models.extractors import GraphFeaturesExtractor
from sb3_blocks.models.policies import GraphContinuousCritic, GraphPolicyOptions, xavier_reset
from sb3_blocks.models.sac import checked_warmup_steps


class GraphQuantileCritic(GraphContinuousCritic):
    r"""``n_critics`` graph quantile critics :math:`Z_k(s, a)`, the action in every node.

    A drop-in for sb3-contrib's TQC ``Critic``: :class:`GraphContinuousCritic` with
    ``n_quantiles`` outputs per critic, and a ``forward`` that stacks them.

    :param observation_space: the Dict space of a FetchBlockConstruction env
    :param action_space: the Box action space
    :param net_arch: hidden sizes of each critic's MLP head after pooling
    :param activation_fn: activation class of the MLP heads
    :param normalize_images: unused (no images), kept for sb3-contrib's signature
    :param n_quantiles: quantiles per critic (sb3-contrib's default 25)
    :param n_critics: number of critics
    :param share_features_extractor: must be False (see :class:`GraphContinuousCritic`)
    :param graph_kwargs: keyword arguments of the graph networks (see
        :data:`~sb3_blocks.models.policies.GRAPH_KWARGS`)
    :param fuse_critics: run the critics as one batched network (dense backend only)
    :raises ValueError: for ``n_quantiles < 1``, ``share_features_extractor=True`` or a space
        that is not a FetchBlockConstruction Dict

    Shapes:
        - **input:** an observation dict, actions ``(B, A)``
        - **output:** ``(B, n_critics, n_quantiles)``
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: List[int],
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        normalize_images: bool = True,
        n_quantiles: int = 25,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        graph_kwargs: Optional[Dict[str, Any]] = None,
        fuse_critics: bool = True,
    ) -> None:
        if n_quantiles < 1:
            raise ValueError(f"GraphQuantileCritic needs n_quantiles >= 1, got {n_quantiles}")
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            activation_fn,
            normalize_images=normalize_images,
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
            graph_kwargs=graph_kwargs,
            fuse_critics=fuse_critics,
            n_outputs=n_quantiles,
        )
        self.n_quantiles = int(n_quantiles)
        #: all quantiles of all critics, as sb3-contrib's ``Critic.quantiles_total`` (used by ``TQC.train``)
        self.quantiles_total = self.n_quantiles * self.n_critics

    def forward(self, obs: PyTorchObs, actions: Tensor) -> Tensor:  # type: ignore[override]
        nodes, mask = self._nodes(obs, actions)
        if self.fused:
            return self.q_net(nodes, mask).transpose(0, 1)
        return torch.stack([q_net(nodes, mask)[0] for q_net in self.q_networks], dim=1)


class GraphTQCPolicy(GraphPolicyOptions, TQCPolicy):
    """TQC policy with a relational actor and relational quantile critics.

    Accepts every argument of sb3-contrib's :class:`~sb3_contrib.tqc.policies.TQCPolicy`,
    with graph defaults, plus the graph ones of
    :class:`~sb3_blocks.models.policies.GraphSACPolicy` (``features_extractor_kwargs`` set
    the graph network of the actor and, unless ``critic_graph_kwargs`` is given, of the
    critics).

    :param observation_space: the Dict space of a FetchBlockConstruction env (any ``N``,
        padded or not)
    :param action_space: the Box action space
    :param lr_schedule: learning-rate schedule
    :param net_arch: hidden sizes of the MLPs after pooling, a list for both or
        ``dict(pi=[...], qf=[...])`` (default ``[64, 64, 64]``)
    :param activation_fn: activation of those MLPs (``nn.LeakyReLU``)
    :param use_sde: gSDE exploration (as sb3-contrib)
    :param log_std_init: initial log-std with gSDE (as sb3-contrib)
    :param use_expln: as sb3-contrib
    :param clip_mean: as sb3-contrib
    :param features_extractor_class: the actor's extractor (:class:`GraphFeaturesExtractor`)
    :param features_extractor_kwargs: its keyword arguments
    :param normalize_images: unused (no images)
    :param optimizer_class: optimizer (Adam)
    :param optimizer_kwargs: optimizer keyword arguments; for Adam / AdamW without ``fused``
        or ``foreach``, ``fused=True`` is added (see
        :func:`~sb3_blocks.models.policies.default_optimizer_kwargs`)
    :param n_quantiles: quantiles per critic (25)
    :param n_critics: number of critics (2), each its own network
    :param share_features_extractor: must be False (the action is part of every critic node)
    :param critic_graph_kwargs: graph-network keyword arguments of the critics (default: the
        graph entries of ``features_extractor_kwargs``)
    :param fuse_critics: evaluate the critics in one batched pass (dense backend)
    :param head_init_gain: Xavier gain of the actor's mean and log-std layers (0.01)
    :param compile_networks: ``torch.compile`` the graph networks (state dict unchanged)
    :raises ValueError: for ``share_features_extractor=True``, unknown ``critic_graph_kwargs``,
        ``n_quantiles < 1`` or a space that is not a FetchBlockConstruction Dict
    """

    critic: GraphQuantileCritic  # type: ignore[assignment]
    critic_target: GraphQuantileCritic  # type: ignore[assignment]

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
        n_quantiles: int = 25,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        critic_graph_kwargs: Optional[Dict[str, Any]] = None,
        fuse_critics: bool = True,
        head_init_gain: float = 0.01,
        compile_networks: bool = False,
    ) -> None:
        super().__init__(**self._graph_init(locals()))

    def make_actor(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> Actor:
        """sb3-contrib's actor, re-initialised: Xavier hidden layers, small Xavier mean/log-std heads."""
        actor = super().make_actor(features_extractor)
        xavier_reset(actor.latent_pi)
        xavier_reset([actor.mu, actor.log_std], self.head_init_gain)  # with gSDE, log_std is a parameter: skipped
        self._compile_graph_networks(actor)
        return actor

    def make_critic(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> GraphQuantileCritic:  # type: ignore[override]
        critic = self._graph_critic(features_extractor, GraphQuantileCritic)
        assert isinstance(critic, GraphQuantileCritic)
        return critic


@contextmanager
def steps_skipped(optimizers: Sequence[Optional[torch.optim.Optimizer]]) -> Iterator[None]:
    """Inside the block, ``step()`` of each optimizer given (``None`` entries ignored) does
    nothing: parameters and optimizer state keep their values; restored afterwards."""
    skipped = [optimizer for optimizer in optimizers if optimizer is not None]
    for optimizer in skipped:
        optimizer.step = _no_step  # type: ignore[method-assign, assignment]  # the instance's, over the class's
    try:
        yield
    finally:
        for optimizer in skipped:
            del optimizer.step


def _no_step(*args: Any, **kwargs: Any) -> None:
    return None


class GraphTQC(ExecutedActionMixin, TQC):
    """sb3-contrib's TQC, plus the short policy name ``"GraphPolicy"`` for
    :class:`GraphTQCPolicy` and a critic warm-up (see the module docstring).

    It stores the action an env reports as executed (``info["executed_action"]``,
    :class:`~sb3_blocks.models.executed.ExecutedActionMixin`) in place of the proposed one.
    Identical to :class:`sb3_contrib.TQC` otherwise; ``TQC.policy_aliases`` itself is not
    changed.  ``GraphTQC("GraphPolicy", env, ...)`` equals ``TQC(GraphTQCPolicy, env, ...)``.

    :param args: TQC's positional arguments (``policy``, ``env``, ...)
    :param critic_warmup_steps: number of first updates (``_n_updates`` below it) in which
        only the critics learn (0, the default: TQC's updates from the first)
    :param kwargs: TQC's keyword arguments
    :raises ValueError: if ``critic_warmup_steps`` is not an integer >= 0
    """

    policy_aliases: ClassVar[Dict[str, Type[BasePolicy]]] = {  # type: ignore[misc]
        **TQC.policy_aliases,
        "GraphPolicy": GraphTQCPolicy,
    }

    def __init__(self, *args: Any, critic_warmup_steps: int = 0, **kwargs: Any) -> None:
        self.critic_warmup_steps = checked_warmup_steps(critic_warmup_steps)
        super().__init__(*args, **kwargs)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """TQC's ``gradient_steps`` updates; those in the warm-up skip the actor's and the
        entropy coefficient's optimizer steps.

        :param gradient_steps: number of updates
        :param batch_size: transitions per update
        """
        warm = min(gradient_steps, max(0, self.critic_warmup_steps - self._n_updates))
        if warm:
            with steps_skipped([self.actor.optimizer, self.ent_coef_optimizer]):
                super().train(warm, batch_size)
        if gradient_steps > warm:
            super().train(gradient_steps - warm, batch_size)


__all__ = ["GraphQuantileCritic", "GraphTQC", "GraphTQCPolicy", "steps_skipped"]
