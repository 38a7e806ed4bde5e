r"""Graph-aware TD3 policy: a deterministic relational actor and relational critics.

* **Actor**: SB3's TD3 :class:`~stable_baselines3.td3.policies.Actor` on a
  :class:`~sb3_blocks.models.extractors.GraphFeaturesExtractor`: nodes -> graph network ->
  pooled vector -> MLP (``[64, 64, 64]``) -> ``tanh`` action.  Xavier initialisation, the
  output layer scaled down (``head_init_gain``) so that the initial actions are near 0.
* **Critics**: :class:`~sb3_blocks.models.policies.GraphContinuousCritic`, the action in
  every node :math:`[X_i \| a]`, as :class:`~sb3_blocks.models.policies.GraphSACPolicy`'s.
  SB3's ``TD3Policy._build`` makes the target actor and critics and ``TD3.train`` updates
  them.

Usage::

    from stable_baselines3 import TD3, HerReplayBuffer
    from sb3_blocks.models import GraphTD3, GraphTD3Policy, normal_action_noise

    model = TD3(GraphTD3Policy, env, action_noise=normal_action_noise(0.1),
                replay_buffer_class=HerReplayBuffer)
    # or by the short name (TD3.policy_aliases itself is untouched):
    model = GraphTD3("GraphPolicy", env, action_noise=normal_action_noise(0.1),
                     replay_buffer_class=HerReplayBuffer)

:class:`~sb3_blocks.models.policies.GraphPolicyOptions` holds the graph options that this
policy shares with :class:`~sb3_blocks.models.policies.GraphSACPolicy` and
:class:`~sb3_blocks.models.tqc.GraphTQCPolicy`.
"""

from __future__ import annotations

from typing import Any, ClassVar, Dict, List, Optional, Type, Union

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn

from sb3_blocks.models.executed import ExecutedActionMixin
from sb3_blocks.models.extractors import GraphFeaturesExtractor
from sb3_blocks.models.policies import GraphContinuousCritic, GraphPolicyOptions, xavier_reset


def normal_action_noise(std: float, n_actions: int = 4) -> NormalActionNoise:
    """Zero-mean Gaussian exploration noise of standard deviation ``std`` on every action
    dimension: rl-zoo3's ``noise_type: normal`` with ``noise_std: std``, for a config entry
    (``action_noise: "normal_action_noise(0.1)"``).

    :param std: standard deviation of the noise (in units of the [-1, 1] action range)
    :param n_actions: action size (4 for FetchBlockConstruction)
    :return: SB3's :class:`~stable_baselines3.common.noise.NormalActionNoise`
    :raises ValueError: for a negative ``std`` or ``n_actions < 1``
    """
    if std < 0 or n_actions < 1:
        raise ValueError(f"normal_action_noise needs std >= 0 and n_actions >= 1, got std={std}, n_actions={n_actions}")
    return NormalActionNoise(mean=np.zeros(n_actions), sigma=np.full(n_actions, float(std)))


class GraphTD3Policy(GraphPolicyOptions, TD3Policy):
    """TD3 policy with a deterministic relational actor and relational critics.

    Accepts every argument of SB3's :class:`~stable_baselines3.td3.policies.TD3Policy`, with
    graph defaults, plus the graph ones of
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
    :param features_extractor_class: the actor's extractor (:class:`GraphFeaturesExtractor`)
    :param features_extractor_kwargs: its keyword arguments
    :param normalize_images: unused (no images)
    :param optimizer_class: optimizer (Adam)
    :param optimizer_kwargs: optimizer keyword arguments; for Adam / AdamW without ``fused``
        or ``foreach``, ``fused=True`` is added (see
        :func:`~sb3_blocks.models.policies.default_optimizer_kwargs`)
    :param n_critics: number of critics (2), each its own network
    :param share_features_extractor: must be False (the action is part of every critic node)
    :param critic_graph_kwargs: graph-network keyword arguments of the critics (default: the
        graph entries of ``features_extractor_kwargs``)
    :param fuse_critics: evaluate the critics in one batched pass (dense backend)
    :param head_init_gain: Xavier gain of the actor's output layer (0.01: initial actions ~ 0)
    :param compile_networks: ``torch.compile`` the graph networks (state dict unchanged)
    :raises ValueError: for ``share_features_extractor=True``, unknown ``critic_graph_kwargs``
        or a space that is not a FetchBlockConstruction Dict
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

    def make_actor(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> Actor:
        """SB3's TD3 actor on the graph extractor: Xavier hidden layers, a small Xavier output layer."""
        actor = super().make_actor(features_extractor)
        linears = [layer for layer in actor.mu if isinstance(layer, nn.Linear)]
        xavier_reset(linears[:-1])
        xavier_reset(linears[-1:], self.head_init_gain)
        self._compile_graph_networks(actor)
        return actor

    def make_critic(self, features_extractor: Optional[BaseFeaturesExtractor] = None) -> GraphContinuousCritic:  # type: ignore[override]
        return self._graph_critic(features_extractor, GraphContinuousCritic)


class GraphTD3(ExecutedActionMixin, TD3):
    """SB3's TD3, plus the short policy name ``"GraphPolicy"`` for :class:`GraphTD3Policy`.

    It stores the action an env reports as executed (``info["executed_action"]``,
    :class:`~sb3_blocks.models.executed.ExecutedActionMixin`) in place of the proposed one.
    Identical to :class:`stable_baselines3.TD3` otherwise; ``TD3.policy_aliases`` itself is
    not changed.  ``GraphTD3("GraphPolicy", env, ...)`` equals ``TD3(GraphTD3Policy, env, ...)``.
    """

    policy_aliases: ClassVar[Dict[str, Type[BasePolicy]]] = {  # type: ignore[misc]
        **TD3.policy_aliases,
        "GraphPolicy": GraphTD3Policy,
    }


__all__ = ["GraphTD3", "GraphTD3Policy", "normal_action_noise"]
