"""A replay buffer's observations re-padded to more block slots.

A run's buffer fits only its env's observation space, whose size grows with the number of
block slots ``M`` (:mod:`sb3_blocks.envs.layout`).  Padded observations (``max_blocks``) are
exact zeros in every entry of an empty slot, with ``block_mask`` 0 there, and the rewards
treat an all-zero goal slot as no block (:mod:`sb3_blocks.envs.rewards`).  So a buffer of
``M`` slots is, with zeros appended to each block part, a buffer of ``M' > M`` slots that
holds the same episodes, rewards and relabelled goals; the graph networks are indifferent
to ``M``.  This is what lets the 2-block stage's data go on into a 3-block stage (a stage
whose env has more slots, or ``--replay-buffer`` into a run padded to more), as the first
stage's data went on into the 2-block stage (BENCHMARKS.md, twelfth session)::

    from sb3_blocks.training.slots import widen_buffer
    widen_buffer(model.replay_buffer, env.observation_space)  # in place

The widened arrays replace the old ones (the buffer's memory grows by ``(M' - M) / M`` of
its block part for as long as it lives).
"""

from __future__ import annotations

from typing import Dict, Optional

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.preprocessing import get_obs_shape

from sb3_blocks.envs.layout import BLOCK_OBS_DIM, GOAL_DIM, GRIPPER_GOAL_DIM, ROBOT_OBS_DIM
from sb3_blocks.models.graph import MASK_KEY, block_slots


def widening_problem(source: spaces.Space, target: spaces.Space) -> Optional[str]:
    """Why a buffer of ``source`` observations cannot be widened to ``target``, or None if it can.

    It can when both are FetchBlockConstruction Dict spaces, ``target`` has at least as many
    block slots, and ``target`` is padded (has ``block_mask``) where the slot counts differ
    or ``source`` is padded.

    :param source: the buffer's observation space
    :param target: the observation space it should fit
    """
    try:
        n_source, source_padded = block_slots(source)
        n_target, target_padded = block_slots(target)
    except ValueError as error:
        return str(error)
    if source_padded and not target_padded:
        return "the buffer is padded (has block_mask) and the env is not; pad the env (max_blocks) to take it"
    if n_target < n_source:
        return f"the buffer has {n_source} block slots, the env only {n_target} (a buffer cannot be narrowed)"
    if n_target > n_source and not target_padded:
        return (
            f"the env has {n_target} unpadded block slots; make it padded (max_blocks: {n_target}) to take {n_source}"
        )
    return None


def _widen_observations(
    observations: Dict[str, np.ndarray], n_source: int, target: spaces.Dict
) -> Dict[str, np.ndarray]:
    """Arrays ``(size, n_envs, dim)`` of ``n_source`` slots, laid out for ``target``."""
    n_target, _ = block_slots(target)
    lead = observations["observation"].shape[:2]
    cut = {"observation": ROBOT_OBS_DIM + BLOCK_OBS_DIM * n_source}
    for key in ("achieved_goal", "desired_goal"):
        cut[key] = GOAL_DIM * n_source
    widened: Dict[str, np.ndarray] = {}
    for key, space in target.spaces.items():
        assert space.shape is not None, "block_slots accepted only 1-d Box entries"
        out = np.zeros(lead + space.shape, dtype=space.dtype)
        if key == MASK_KEY:
            out[..., :n_source] = observations.get(key, 1.0)
        elif key == "observation":
            out[..., : cut[key]] = observations[key]
        else:  # goals: the block positions, then the gripper slot at the end
            old = observations[key]
            out[..., : cut[key]] = old[..., : cut[key]]
            out[..., GOAL_DIM * n_target :] = old[..., -GRIPPER_GOAL_DIM:]
        widened[key] = out
    return widened


def widen_buffer(buffer: DictReplayBuffer, observation_space: spaces.Space) -> bool:
    """Re-pad ``buffer``'s observations, in place, to the block slots of ``observation_space``.

    Every stored entry keeps its values; the new slots are zeros (``block_mask`` 0), and a
    buffer without ``block_mask`` gets one of ones for its slots.  Everything else (actions,
    rewards, episode bounds, HER's infos) is unchanged.

    :param buffer: a Dict replay buffer of FetchBlockConstruction observations (HER's too)
    :param observation_space: the space the buffer must fit
    :return: whether anything changed (False when the spaces are already equal)
    :raises ValueError: when the buffer cannot be widened to that space (fewer slots, an
        unpadded target with more slots, or not FetchBlockConstruction observations)
    """
    source = buffer.observation_space
    if source == observation_space:
        return False
    problem = widening_problem(source, observation_space)
    if problem is not None:
        raise ValueError(f"cannot widen the replay buffer to {observation_space}: {problem}")
    assert isinstance(observation_space, spaces.Dict), "block_slots accepted only Dict spaces"
    n_source, _ = block_slots(source)
    buffer.observations = _widen_observations(buffer.observations, n_source, observation_space)
    buffer.next_observations = _widen_observations(buffer.next_observations, n_source, observation_space)
    buffer.observation_space = observation_space
    buffer.obs_shape = get_obs_shape(observation_space)  # type: ignore[assignment]
    return True


__all__ = ["widen_buffer", "widening_problem"]
