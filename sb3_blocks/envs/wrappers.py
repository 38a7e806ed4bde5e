"""Training-time wrappers of the FetchBlockConstruction envs.

:class:`ScriptedTakeover` lets a scripted controller finish some of the episodes in which the
learning policy stalls, so that the replay buffer holds continuations that succeed from the
states the policy gets stuck in.  An off-policy learner must then store the action that was
executed, not the one it proposed: the wrapper reports it as ``info["executed_action"]``,
which :class:`sb3_blocks.models.GraphSAC` (and ``GraphTQC``, ``GraphTD3``) store in its place.
:class:`ReleaseTakeover` opens the fingers for the policy, now and then, where it holds a block
at its goal too long.  Both share :class:`GuidedEpisodes`, which draws the episodes they may act
in.  Use them on training envs only; evaluations must see the policy alone.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, SupportsFloat, Tuple

import gymnasium as gym
import numpy as np

from sb3_blocks.envs.rewards import DISTANCE_THRESHOLD, split_goal
from sb3_blocks.envs.scripted import TABLE_HEIGHT, PickAndPlaceScript

#: The info key under which a wrapper reports the action it executed in place of the agent's.
EXECUTED_ACTION = "executed_action"


def held_placed_block(obs: Dict[str, np.ndarray], info: Dict[str, Any]) -> int:
    """The block the gripper holds at its own goal while another block is misplaced, or -1.

    :param obs: a FetchBlockConstruction observation (``achieved_goal``, ``desired_goal``)
    :param info: its info (``held``, one entry per block slot; ``n_blocks``, the active ones)
    :return: the held block's index, or -1 when no block is held, the held one is not at its
        goal, or every block is at its goal
    """
    blocks, goals = split_goal(obs["achieved_goal"])[0], split_goal(obs["desired_goal"])[0]
    n = int(info.get("n_blocks", 0)) or goals.shape[0]
    held = np.asarray(info.get("held", np.zeros(n)), dtype=float).reshape(-1)[:n]
    if not held.any():
        return -1
    at_goal = np.linalg.norm(blocks[:n] - goals[:n], axis=-1) < DISTANCE_THRESHOLD
    grasped = int(np.argmax(held))
    return grasped if at_goal[grasped] and not at_goal.all() else -1


class GuidedEpisodes(gym.Wrapper):
    """Base of the wrappers that act in place of the agent in a share of the episodes.

    At each reset an episode is drawn *guided* with probability ``probability``, from a random
    stream of the wrapper's own (seeded from the reset seed, so the env's starts stay what they
    are unwrapped).  Subclasses decide when and how they act in a guided episode, and report
    each step they take as ``info["executed_action"]`` and ``info["scripted"] = True``.

    :param env: a FetchBlockConstruction env
    :param probability: the share of episodes that are guided, in [0, 1]
    :raises ValueError: if ``probability`` is not in [0, 1] or the env has no Dict observation
        with ``observation``, ``achieved_goal`` and ``desired_goal``
    """

    def __init__(self, env: gym.Env, probability: float) -> None:
        super().__init__(env)
        name = type(self).__name__
        if isinstance(probability, bool) or not isinstance(probability, (int, float)) or not 0 <= probability <= 1:
            raise ValueError(f"{name} probability must be a share of episodes in [0, 1], got {probability!r}")
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or not {"observation", "achieved_goal", "desired_goal"} <= set(
            space.spaces
        ):
            raise ValueError(
                f"{name} needs a FetchBlockConstruction env (a Dict observation with 'observation', "
                f"'achieved_goal' and 'desired_goal'), got observation space {space}"
            )
        self.probability = float(probability)
        self._rng = np.random.default_rng()
        self.guided = False

    def _seeded(self, seed: int) -> None:
        """Hook: the wrapper's stream was just seeded from reset seed ``seed``."""

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[Any, Dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng([seed, 0x5C21])
            self._seeded(seed)
        self.guided = self.probability > 0 and bool(self._rng.uniform() < self.probability)
        return obs, info

    @staticmethod
    def _report(info: Dict[str, Any], action: np.ndarray) -> Dict[str, Any]:
        return {**info, EXECUTED_ACTION: np.asarray(action, dtype=np.float32), "scripted": True}


class ScriptedTakeover(GuidedEpisodes):
    """In a share of the episodes, once the reward has not risen for ``stall_steps`` steps, a
    :class:`~sb3_blocks.envs.scripted.PickAndPlaceScript` acts instead of the agent until the
    episode ends.

    The stall rule: the episode's best reward so far has not been beaten for ``stall_steps``
    consecutive steps and the task is not solved.  With the Incremental reward (minus the
    misplaced blocks) that is "no block placed for ``stall_steps`` steps": e.g. the hover of a
    3-block policy above its first placed block (BENCHMARKS.md, twenty-fourth to
    twenty-sixth sessions).  Episodes are drawn guided with probability ``probability`` at
    each reset; an unguided episode is the agent's alone.

    Every step the script takes carries ``info["executed_action"]`` (the ``(4,)`` action sent
    to the env) and ``info["scripted"] = True``; the agent's action of that step is ignored.
    The rewards, successes and episode ends are the env's own, so a Monitor inside this wrapper
    counts the script's successes as the episode's.

    :param env: a FetchBlockConstruction env (its observation is what the script reads)
    :param probability: the share of episodes that may be taken over, in [0, 1]
    :param stall_steps: steps without a better reward after which a guided episode is taken over
    :param noise: standard deviation of Gaussian noise on the script's motion actions
    :param gain: the script's action per metre of position error
    :param extra_steps: a taken-over episode may run this many steps past its time limit
        (the env's truncation is held back until the task is solved or they are spent), so that
        the script can finish a construction begun late; 0: the env's own limit.  Wrap inside
        SB3's ``Monitor`` (:mod:`sb3_blocks.training.env_wrappers` does) so that it counts
        the episode's real length
    :param funnel: the script's teaching version acts (``PickAndPlaceScript(funnel=True)``)
    :raises ValueError: if ``probability`` is not in [0, 1], ``stall_steps`` is not a positive
        integer, or the env has no Dict observation with ``observation``, ``achieved_goal`` and
        ``desired_goal``
    """

    def __init__(
        self,
        env: gym.Env,
        probability: float = 0.3,
        stall_steps: int = 20,
        noise: float = 0.1,
        gain: float = 10.0,
        extra_steps: int = 0,
        funnel: bool = False,
    ) -> None:
        super().__init__(env, probability)
        if isinstance(stall_steps, bool) or not isinstance(stall_steps, (int, np.integer)) or stall_steps < 1:
            raise ValueError(f"ScriptedTakeover stall_steps must be a positive integer, got {stall_steps!r}")
        if isinstance(extra_steps, bool) or not isinstance(extra_steps, (int, np.integer)) or extra_steps < 0:
            raise ValueError(f"ScriptedTakeover extra_steps must be an integer >= 0, got {extra_steps!r}")
        self.extra_steps = int(extra_steps)
        self.stall_steps = int(stall_steps)
        table = float(getattr(env.unwrapped, "height_offset", TABLE_HEIGHT))
        self.script = PickAndPlaceScript(gain=gain, noise=noise, table_height=table, funnel=funnel)
        self.active = False
        self._obs: Optional[Dict[str, np.ndarray]] = None
        self._best = -np.inf
        self._since_best = 0
        self._overtime = 0

    def _seeded(self, seed: int) -> None:
        self.script.seed(int(self._rng.integers(2**32)))

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[Any, Dict]:
        obs, info = super().reset(seed=seed, options=options)
        self.active = False
        self._obs = obs
        self._best = -np.inf
        self._since_best = 0
        self._overtime = 0
        return obs, info

    def step(self, action: Any) -> Tuple[Any, SupportsFloat, bool, bool, Dict[str, Any]]:
        scripted = self.active
        if scripted:
            assert self._obs is not None, "step() before reset()"
            action = self.script(self._obs)
        obs, reward, terminated, truncated, info = self.env.step(action)
        if scripted:
            info = self._report(info, action)
            if truncated and not terminated:
                if self._overtime < self.extra_steps and not info.get("is_success"):
                    truncated = False  # the script goes on past the limit
                self._overtime += 1
        self._obs = obs
        if float(reward) > self._best:
            self._best, self._since_best = float(reward), 0
        else:
            self._since_best += 1
        if self.guided and not self.active and self._since_best >= self.stall_steps and not info.get("is_success"):
            self.active = True
        return obs, reward, terminated, truncated, info


class ReleaseTakeover(GuidedEpisodes):
    """In a share of the episodes, a scripted release of a block held at its goal too long.

    The failure it targets: a 3-block policy that places a block at its goal and holds it
    there to the end while another block is misplaced, and critics that rate holding above
    opening there although opening succeeds more often (BENCHMARKS.md, twenty-eighth session:
    one forced release raised success from 0.34 to 0.46 on the same 100 starts).  In a guided
    episode, once the gripper has held a block at its own goal for ``hold_steps`` consecutive
    steps while another block is misplaced (:func:`held_placed_block`), the wrapper acts for
    ``open_steps + rise_steps`` steps: the fingers open without motion for ``open_steps``, then
    the gripper rises at ``rise_speed`` (of the action's range) with the fingers open for
    ``rise_steps``; then the agent acts again.  With ``scripted_hold = k > 0`` the wrapper
    first holds on itself for ``k`` steps (fingers closed, no motion) and then releases, so
    that the buffer also holds what holding on leads to (e.g. ``hold_steps: 1,
    scripted_hold: 10``: from the first step a block is held at its goal).  At most
    ``max_releases`` releases per episode; ``releases`` counts this episode's,
    ``released_block`` is the last one's block (-1: none) and ``releasing`` says whether one
    (its scripted hold included) is under way.

    Each step it takes carries ``info["executed_action"]`` and ``info["scripted"] = True``,
    so that :class:`sb3_blocks.models.GraphSAC` stores the release, and the critics see what
    opening leads to at the states where the policy holds on.  Rewards, successes and episode
    ends are the env's own.  Steps another wrapper inside this one scripted (``scripted`` in
    their info) do not count towards ``hold_steps``.

    :param env: a FetchBlockConstruction env
    :param probability: the share of episodes in which releases happen, in [0, 1]
    :param hold_steps: consecutive steps a placed block is held, with another misplaced,
        before a release
    :param open_steps: steps the fingers open without motion
    :param rise_steps: steps the gripper then rises with the fingers open
    :param rise_speed: the rise's vertical action, in (0, 1]
    :param max_releases: releases per episode at most
    :param scripted_hold: steps the wrapper holds the block itself before it releases it; 0:
        none
    :raises ValueError: naming the setting to fix, or if the env is not a FetchBlockConstruction
        env
    """

    def __init__(
        self,
        env: gym.Env,
        probability: float = 0.5,
        hold_steps: int = 10,
        open_steps: int = 3,
        rise_steps: int = 3,
        rise_speed: float = 0.5,
        max_releases: int = 1,
        scripted_hold: int = 0,
    ) -> None:
        super().__init__(env, probability)
        for name, value, least in (
            ("hold_steps", hold_steps, 1),
            ("open_steps", open_steps, 1),
            ("rise_steps", rise_steps, 0),
            ("max_releases", max_releases, 1),
            ("scripted_hold", scripted_hold, 0),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise ValueError(f"ReleaseTakeover {name} must be an integer >= {least}, got {value!r}")
        if isinstance(rise_speed, bool) or not isinstance(rise_speed, (int, float)) or not 0 < rise_speed <= 1:
            raise ValueError(f"ReleaseTakeover rise_speed must be in (0, 1], got {rise_speed!r}")
        self.hold_steps = int(hold_steps)
        self.max_releases = int(max_releases)
        opening = np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)
        rising = np.array([0.0, 0.0, float(rise_speed), 1.0], dtype=np.float32)
        closing = np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32)
        self.release = [closing] * int(scripted_hold) + [opening] * int(open_steps) + [rising] * int(rise_steps)
        self.releases = 0
        self.released_block = -1
        self._queue: List[np.ndarray] = []
        self._held_run = 0

    @property
    def releasing(self) -> bool:
        """Whether the next step is a release's (the release under way is not finished)."""
        return bool(self._queue)

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[Any, Dict]:
        obs, info = super().reset(seed=seed, options=options)
        self.releases, self.released_block, self._queue, self._held_run = 0, -1, [], 0
        return obs, info

    def step(self, action: Any) -> Tuple[Any, SupportsFloat, bool, bool, Dict[str, Any]]:
        releasing = bool(self._queue)
        if releasing:
            action = self._queue.pop(0)
        obs, reward, terminated, truncated, info = self.env.step(action)
        if releasing:
            info = self._report(info, action)
            self._held_run = 0
        else:
            block = -1 if info.get("scripted") else held_placed_block(obs, info)
            self._held_run = self._held_run + 1 if block >= 0 else 0
            if self.guided and self.releases < self.max_releases and self._held_run >= self.hold_steps:
                self._queue, self._held_run, self.released_block = list(self.release), 0, block
                self.releases += 1
        return obs, reward, terminated, truncated, info
