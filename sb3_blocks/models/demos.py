r"""Demonstrated transitions in the replay buffer, and a behaviour-cloning term filtered by the critic.

A training wrapper that acts in the agent's place (e.g.
:class:`sb3_blocks.envs.wrappers.ScriptedTakeover`) marks its steps ``info["scripted"] =
True``.  Such transitions enter the replay buffer like any other, and the critic learns from
them through the TD target; nothing pulls the actor to the demonstrated actions except that
critic.  The remedy of Nair et al. (2018, "Overcoming exploration in reinforcement learning
with demonstrations", on Fetch block stacking) adds a behaviour-cloning term to the actor's
loss on the demonstrated transitions, kept only where the critic rates the demonstrated
action above the policy's own (the *Q-filter*):

.. math::

    L_{BC} = \lambda \, \frac{1}{|D|} \sum_{(s, a) \in D}
        \mathbb{1}\left[\min_j Q_j(s, a) > \min_j Q_j(s, \mu(s))\right] \, \lVert \mu(s) - a \rVert^2

with :math:`D` a batch of demonstrated transitions (their real goals, no relabelling), :math:`a`
the stored (executed, scaled) action and :math:`\mu(s)` the actor's deterministic action.

:class:`DemoIndex` keeps, for one replay buffer, which stored transitions are demonstrations
(a boolean per slot, updated as transitions are stored, rebuilt from the buffer's stored
infos when the buffer is another one, e.g. after ``load_replay_buffer``), and samples
batches of them.  :func:`q_filtered_bc_loss` is the term above.
:class:`sb3_blocks.models.GraphSAC` uses both when ``bc_coef > 0``.
"""

from __future__ import annotations

from typing import Any, Dict, NamedTuple, Optional, Sequence

import numpy as np
import torch
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.her import HerReplayBuffer
from torch import Tensor

#: The info key with which a wrapper marks a step it took in the agent's place.
DEMO_KEY = "scripted"


def _stores_infos(buffer: ReplayBuffer) -> bool:
    return isinstance(buffer, HerReplayBuffer) and bool(buffer.copy_info_dict)


class DemoIndex:
    """Which slots of a replay buffer hold demonstrated transitions (``info[key]`` true).

    The index follows one buffer at a time: :meth:`sync` rebuilds it from the buffer's stored
    infos when the buffer is not the one it follows (a new or a loaded one), and :meth:`record`
    marks each newly stored transition, so that the index equals what a rebuild would give.
    The buffer must store its infos (SB3's ``HerReplayBuffer(copy_info_dict=True)``), or
    a resumed run would forget which stored transitions were demonstrations.

    :param key: the info key that marks a demonstrated step
    """

    def __init__(self, key: str = DEMO_KEY) -> None:
        self.key = key
        self._buffer: Optional[ReplayBuffer] = None
        self.mask = np.zeros((0, 1), dtype=bool)

    def sync(self, buffer: ReplayBuffer) -> None:
        """Follow ``buffer``: rebuild the index from its stored infos unless it is the
        buffer already followed.

        :param buffer: the replay buffer
        :raises ValueError: if the buffer does not store infos (``copy_info_dict``)
        """
        if buffer is self._buffer:
            return
        if not _stores_infos(buffer):
            raise ValueError(
                f"behaviour cloning on demonstrated steps (bc_coef > 0) needs a HerReplayBuffer with "
                f"copy_info_dict=True, which stores each step's info['{self.key}']; got {type(buffer).__name__}"
                f"{'' if not isinstance(buffer, HerReplayBuffer) else ' with copy_info_dict=False'}"
            )
        assert isinstance(buffer, HerReplayBuffer)
        stored = buffer.buffer_size if buffer.full else buffer.pos
        mask = np.zeros((buffer.buffer_size, buffer.n_envs), dtype=bool)
        infos = buffer.infos[:stored]
        for row in range(stored):
            for env in range(buffer.n_envs):
                info = infos[row, env]
                mask[row, env] = bool(info.get(self.key, False)) if isinstance(info, dict) else False
        self.mask = mask
        self._buffer = buffer

    def record(self, buffer: ReplayBuffer, position: int, infos: Sequence[Dict[str, Any]]) -> None:
        """Mark the transitions just stored at ``position`` (one per env) from their infos.

        :param buffer: the buffer they were stored in (ignored unless it is the one followed:
            :meth:`sync` reads them from its infos then)
        :param position: the slot they were stored in (the buffer's ``pos`` before ``add``)
        :param infos: the step's infos, one per env
        """
        if buffer is not self._buffer:
            return
        self.mask[position] = [bool(info.get(self.key, False)) for info in infos]

    def valid(self) -> np.ndarray:
        """Flat indices (into ``(buffer_size, n_envs)``) of the demonstrated transitions that
        can be sampled: their episode is complete and not being overwritten (HER's rule)."""
        assert self._buffer is not None, "call sync(buffer) first"
        assert isinstance(self._buffer, HerReplayBuffer), "sync() follows HER buffers only"
        return np.flatnonzero(self.mask & (self._buffer.ep_length > 0))

    @property
    def count(self) -> int:
        """Number of demonstrated transitions in the followed buffer."""
        return int(self.mask.sum())

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None) -> Optional[DictReplayBufferSamples]:
        """A batch of demonstrated transitions with their real goals (drawn uniformly, with
        replacement), or None when the buffer holds none that can be sampled.

        :param batch_size: transitions in the batch
        :param env: the VecNormalize to normalise observations with, as in ``buffer.sample``
        """
        indices = self.valid()
        if len(indices) == 0:
            return None
        assert isinstance(self._buffer, HerReplayBuffer), "sync() follows HER buffers only"
        chosen = np.random.choice(indices, size=batch_size, replace=True)
        rows, envs = np.unravel_index(chosen, self.mask.shape)
        return self._buffer._get_real_samples(rows, envs, env)


class BCTerm(NamedTuple):
    """The behaviour-cloning term of one batch: the loss (with its graph), and the share of
    the batch that the Q-filter kept."""

    loss: Tensor
    kept: float


def q_filtered_bc_loss(
    actor: Any, critic: Any, demos: DictReplayBufferSamples, coef: float, q_filter: bool = True
) -> BCTerm:
    r""":math:`L_{BC}` of the module docstring on one batch of demonstrated transitions.

    The Q-filter is evaluated without gradients (one critic pass over the demonstrated and the
    policy's actions together); the loss differentiates the actor only.

    :param actor: SB3's SAC actor (``actor(obs, deterministic=True)`` is :math:`\mu(s)`)
    :param critic: the critics (``critic(obs, actions)`` returns one ``(B, 1)`` tensor per critic)
    :param demos: the demonstrated transitions (``observations``, ``actions`` scaled to ``[-1, 1]``)
    :param coef: :math:`\lambda`
    :param q_filter: keep only the transitions where the critics rate the demonstrated action
        higher (False: clone every demonstrated action)
    :return: the loss and the kept share
    """
    mean_actions = actor(demos.observations, deterministic=True)  # (B, A)
    squared = (mean_actions - demos.actions).pow(2).sum(dim=1)  # (B,)
    if q_filter:
        with torch.no_grad():
            both = {key: torch.cat([value, value]) for key, value in demos.observations.items()}
            actions = torch.cat([demos.actions, mean_actions.detach()])
            q_values = torch.cat(critic(both, actions), dim=1).min(dim=1).values  # (2B,)
            q_demo, q_policy = q_values.chunk(2)
            keep = (q_demo > q_policy).to(squared.dtype)
    else:
        keep = torch.ones_like(squared)
    return BCTerm(coef * (keep * squared).mean(), float(keep.mean().item()))


__all__ = ["DEMO_KEY", "BCTerm", "DemoIndex", "q_filtered_bc_loss"]
