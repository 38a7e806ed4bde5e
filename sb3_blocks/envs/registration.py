"""Every FetchBlockConstruction id, generated from one table and registered with Gymnasium.

The table (:func:`registered_ids`):

* the original family: ``N = 1..17`` x rewards x render sizes 42 / 84 x Stackonly x cases,
  also under the paper's spelling (Azize 2021) ``{R}RenderSize``;
* ``_Simple`` (one block starts at its goal) for every original id with ``N >= 2``;
* ``1to{B}Blocks`` (number of blocks drawn per episode, ``B = 2..17``);
* ``_{M}Maxblocks`` (padded observations) for every ``N < M``, ``M`` in :data:`PADDED_SIZES`.

Any other id of the grammar (see :mod:`sb3_blocks.envs.ids`) is made by :func:`make_env`.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, Iterator, Tuple

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec

from sb3_blocks.envs.ids import (
    CASES,
    MAX_BLOCKS,
    RENDER_SIZES,
    REWARD_TYPES,
    EnvId,
    format_env_id,
    parse_env_id,
)

ENTRY_POINT = "sb3_blocks.envs.construction:FetchBlockConstructionEnv"
#: Padded sizes registered as ``_{M}Maxblocks`` ids (others: ``max_blocks=`` or :func:`make_env`).
PADDED_SIZES: Tuple[int, ...] = (2, 3, 4, 5, 6, 8, 10, 12, 17)


def _fields() -> Iterator[Tuple[str, int, bool, str]]:
    return itertools.product(REWARD_TYPES, RENDER_SIZES, (True, False), CASES)


def registered_ids() -> Iterator[EnvId]:
    """The table of registered ids."""
    for reward, render, stack, case in _fields():
        base = EnvId(n_blocks=1, reward_type=reward, render_size=render, stack_only=stack, case=case)
        for n in range(1, MAX_BLOCKS + 1):
            yield dataclasses.replace(base, n_blocks=n)
            if n >= 2:
                yield dataclasses.replace(base, n_blocks=n, simple_case=True)
                yield dataclasses.replace(base, n_blocks=n, n_blocks_min=1)
            for m in PADDED_SIZES:
                if m > n:
                    yield dataclasses.replace(base, n_blocks=n, max_blocks=m)


def seed_spelling(env_id: str) -> str:
    """The same id in the paper's spelling (Azize 2021) of the render-size field (``42RenderSize``)."""
    return env_id.replace("Rendersize_", "RenderSize_")


def register_envs() -> int:
    """Register the table with Gymnasium (idempotent); returns the number of ids registered.

    Specs are inserted into ``gymnasium.registry`` directly: ``gymnasium.register`` checks
    each new id against the whole registry, which is quadratic and takes seconds for a table
    of this size.  The ids are unique by construction, so the check adds nothing here.
    """
    count = 0
    for env_id in registered_ids():
        name = format_env_id(env_id)
        names = (
            (name, seed_spelling(name))
            if env_id.max_blocks is None and not env_id.simple_case and env_id.n_blocks_min is None
            else (name,)
        )
        for alias in names:
            if alias in gym.registry:
                continue
            gym.registry[alias] = EnvSpec(
                id=alias,
                entry_point=ENTRY_POINT,
                max_episode_steps=env_id.max_episode_steps,
                kwargs=env_id.env_kwargs(),
            )
            count += 1
    return count


def check_env_id(env_id: str) -> None:
    """Accept a registered Gymnasium id or any id of our grammar (registered or not).

    :param env_id: the id to check
    :raises ValueError: naming the id and what is wrong with it
    """
    if env_id in gym.registry:
        return
    try:
        parse_env_id(env_id)
    except ValueError as error:
        raise ValueError(f"unknown env id {env_id!r}: {error}") from error


def build_env(env_id: str, **kwargs: Any) -> gym.Env:
    """One env: ours through :func:`make_env` (any id of the grammar), any other registered
    id through ``gymnasium.make``.

    :param env_id: the env id
    :param kwargs: constructor arguments (e.g. ``render_mode``)
    """
    if env_id.split(":")[-1].startswith("FetchBlockConstruction"):
        return make_env(env_id, **kwargs)
    return gym.make(env_id, **kwargs)


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` for any id of the grammar, registered or not.

    :param env_id: a FetchBlockConstruction id (an optional ``sb3_blocks:`` prefix is allowed)
    :param kwargs: constructor arguments that override the id's (e.g. ``render_mode``)
    :raises ValueError: for a malformed id or invalid field, naming the valid values
    """
    parsed = parse_env_id(env_id)
    name = format_env_id(parsed)
    if name not in gym.registry:
        gym.registry[name] = EnvSpec(
            id=name, entry_point=ENTRY_POINT, max_episode_steps=parsed.max_episode_steps, kwargs=parsed.env_kwargs()
        )
    return gym.make(name, **kwargs)
