"""Off-policy learners that store the action an env executed, where it reports one.

A training wrapper that acts in place of the agent now and then (e.g.
:class:`sb3_blocks.envs.wrappers.ScriptedTakeover`) reports the action it sent to the env as
``info["executed_action"]``.  SB3's off-policy algorithms store the action they proposed; for
such steps that would pair the next state and reward with an action that was never taken.
:class:`ExecutedActionMixin` stores the executed one instead (scaled to ``[-1, 1]`` like every
stored action); steps without the key are stored as SB3 stores them.
"""

from __future__ import annotations

from typing import Any, Dict, List

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_blocks.envs.wrappers import EXECUTED_ACTION


class ExecutedActionMixin:
    """Put before an SB3 off-policy algorithm class (``class A(ExecutedActionMixin, SAC)``):
    :meth:`_store_transition` replaces the stored action of every env whose info holds
    ``"executed_action"`` by that action, scaled by the policy's ``scale_action``."""

    policy: Any

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: List[Dict[str, Any]],
    ) -> None:
        rows = [i for i, info in enumerate(infos) if info.get(EXECUTED_ACTION) is not None]
        if rows:
            buffer_action = np.array(buffer_action, copy=True)
            for i in rows:
                executed = np.asarray(infos[i][EXECUTED_ACTION], dtype=buffer_action.dtype)
                buffer_action[i] = self.policy.scale_action(executed.reshape(buffer_action[i].shape))
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[misc]
