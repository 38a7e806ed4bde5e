"""Simulator states saved from episodes, to start later episodes from (``start_states``).

An episode that fails reaches states that no drawn start produces: the blocks' exact
contacts, their velocities, the arm where the policy put it.  A file of such states lets
:class:`~sb3_blocks.envs.construction.FetchBlockConstructionEnv` begin a share of its
training episodes from them (``p_start_from_states``), e.g. from the steps after block 0 is
placed in failed 3-block episodes (``benchmarks/failure_states.py`` writes them).

A state is MuJoCo's integration state (``mj_getState`` with ``mjSTATE_INTEGRATION``: time,
``qpos``, ``qvel``, actuator activations, the warm start, ``ctrl``, applied forces and the
mocap poses), the episode's goals and its number of active blocks.  A file (``.npz``) holds
``K`` states of one scene:

* ``state`` ``(K, S)``: ``S = mj_stateSize(model, mjSTATE_INTEGRATION)``,
* ``goal`` ``(K, n_scene_blocks, 3)``: the goals of every block slot of the scene (zero for
  inactive blocks),
* ``n_blocks`` ``(K,)``: the active blocks of each state's episode,
* ``seed`` and ``step`` ``(K,)``: the reset seed of the episode each state comes from and
  its step in that episode (``-1`` where unknown), to find it again.

Restoring a state sets all of it and then recomputes the derived quantities (``mj_forward``),
as every reset does.  An env step reads positions that MuJoCo's last substep left one
substep (2 ms) behind the state, so the first observation of a restored start differs from
the saved step's observation by that substep's motion (well under a millimetre); the
simulation state itself is restored exactly.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from dataclasses import dataclass
from typing import Sequence, Tuple, Union

import mujoco
import numpy as np

#: What a saved state holds (MuJoCo's state components for exact integration).
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

PathLike = Union[str, "os.PathLike[str]"]


def state_size(model: mujoco.MjModel) -> int:
    """Length of one saved state of ``model``."""
    return int(mujoco.mj_stateSize(model, STATE_SPEC))


def get_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The integration state ``(S,)`` of ``data``."""
    state = np.empty(state_size(model))
    mujoco.mj_getState(model, data, state, STATE_SPEC)
    return state


def set_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Set ``data`` to the integration state ``state`` and recompute what derives from it."""
    mujoco.mj_setState(model, data, np.asarray(state, dtype=np.float64), STATE_SPEC)
    mujoco.mj_forward(model, data)


@dataclass
class StartStates:
    """``K`` saved states of one scene (see the module docstring for the fields)."""

    state: np.ndarray
    goal: np.ndarray
    n_blocks: np.ndarray
    seed: np.ndarray
    step: np.ndarray

    def __post_init__(self) -> None:
        self.state = np.asarray(self.state, dtype=np.float64).reshape(len(self.state), -1)
        self.goal = np.asarray(self.goal, dtype=np.float64)
        self.n_blocks = np.asarray(self.n_blocks, dtype=np.int64).reshape(-1)
        self.seed = np.asarray(self.seed, dtype=np.int64).reshape(-1)
        self.step = np.asarray(self.step, dtype=np.int64).reshape(-1)
        k = len(self.state)
        if self.goal.ndim != 3 or self.goal.shape[0] != k or self.goal.shape[2] != 3:
            raise ValueError(f"start states: goal must have shape ({k}, n_scene_blocks, 3), got {self.goal.shape}")
        for name in ("n_blocks", "seed", "step"):
            if len(getattr(self, name)) != k:
                raise ValueError(
                    f"start states: {name} must have {k} entries (one per state), got {len(getattr(self, name))}"
                )
        if k and (self.n_blocks.min() < 1 or self.n_blocks.max() > self.goal.shape[1]):
            raise ValueError(
                f"start states: n_blocks must lie in 1..{self.goal.shape[1]} (the scene's blocks), "
                f"got {self.n_blocks.min()}..{self.n_blocks.max()}"
            )

    def __len__(self) -> int:
        return len(self.state)

    @property
    def n_scene_blocks(self) -> int:
        """Block slots of the scene the states come from."""
        return int(self.goal.shape[1])

    @classmethod
    def concatenate(cls, parts: Sequence[StartStates]) -> StartStates:
        """One set of the states of ``parts`` (all of one scene), in order."""
        if not parts:
            raise ValueError("start states: nothing to concatenate")
        shapes = {(p.state.shape[1], p.n_scene_blocks) for p in parts}
        if len(shapes) > 1:
            raise ValueError(f"start states from different scenes (state size, blocks): {sorted(shapes)}")
        return cls(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in ("state", "goal", "n_blocks", "seed", "step"))
        )

    def save(self, path: PathLike) -> None:
        """Write the states to ``path`` (``.npz``) atomically: a complete file or none."""
        path = os.fspath(path)
        folder = os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        handle, tmp = tempfile.mkstemp(dir=folder, prefix=".start_states_", suffix=".npz")
        try:
            with os.fdopen(handle, "wb") as file:
                np.savez_compressed(
                    file, state=self.state, goal=self.goal, n_blocks=self.n_blocks, seed=self.seed, step=self.step
                )
            os.chmod(tmp, 0o644)  # mkstemp's 0600 would make the file private to its writer
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise

    @classmethod
    def load(cls, path: PathLike) -> StartStates:
        """Read a file written by :meth:`save`; a missing file or field is a one-line error."""
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ValueError(f"start_states: no file {path!r} (write one with benchmarks/failure_states.py)")
        try:
            with np.load(path, allow_pickle=False) as data:
                fields = {name: data[name] for name in data.files}
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, AttributeError, TypeError) as error:
            raise ValueError(f"start_states: cannot read {path!r} as an .npz file of arrays: {error}") from error
        missing = [f for f in ("state", "goal", "n_blocks") if f not in fields]
        if missing:
            raise ValueError(f"start_states: {path!r} lacks {', '.join(missing)}; is it a start-states file?")
        unknown = np.full(len(fields["state"]), -1)
        try:
            return cls(
                fields["state"],
                fields["goal"],
                fields["n_blocks"],
                fields.get("seed", unknown),
                fields.get("step", unknown),
            )
        except ValueError as error:  # name the file in the field's error
            raise ValueError(f"{path!r}: {error}") from error

    def check_scene(
        self, source: str, model: mujoco.MjModel, n_scene_blocks: int, n_blocks_range: Tuple[int, int]
    ) -> None:
        """Raise a one-line error unless the states fit an env of ``model``, ``n_scene_blocks``
        block slots and ``n_blocks_range`` blocks per episode (``source`` names the file)."""
        if len(self) == 0:
            raise ValueError(f"start_states: {source} holds no states")
        if self.n_scene_blocks != n_scene_blocks or self.state.shape[1] != state_size(model):
            raise ValueError(
                f"start_states: {source} comes from a scene of {self.n_scene_blocks} blocks (state size "
                f"{self.state.shape[1]}); this env's scene has {n_scene_blocks} (state size {state_size(model)})"
            )
        low, high = n_blocks_range
        if self.n_blocks.min() < low or self.n_blocks.max() > high:
            raise ValueError(
                f"start_states: {source} has episodes of {self.n_blocks.min()}..{self.n_blocks.max()} blocks; "
                f"this env draws {low}..{high}"
            )
