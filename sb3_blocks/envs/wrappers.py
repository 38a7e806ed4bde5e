"""Training-time wrappers of the FetchBlockConstruction envs.

:class:`ScriptedTakeover` lets a scripted controller finish some of the episodes in which the
learning policy stalls, so that the replay buffer holds continuations that succeed from the
states the policy gets stuck in.  An off-policy learner must then store the action that was
executed, not the one it proposed: the wrapper reports it as ``info["executed_action"]``,
which :class:`sb3_blocks.models.GraphSAC` (and ``GraphTQC``, ``GraphTD3``) store in its place.
Use it on training envs only; evaluations must see the policy alone.
"""

from __future__ import annotations

from typing import Any, Dict, Optional, SupportsFloat, Tuple

import gymnasium as gym
import numpy as np

from sb3_blocks.envs.scripted import TABLE_HEIGHT, PickAndPlaceScript

#: The info key under which a wrapper reports the action it executed in place of the agent's.
EXECUTED_ACTION = "executed_action"


class ScriptedTakeover(gym.Wrapper):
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
    :raises ValueError: if ``probability`` is not in [0, 1], ``stall_steps`` is not a positive
        integer, or the env has no Dict observation with ``observation`` and ``desired_goal``
    """

    def __init__(
        self,
        env: gym.Env,
        probability: float = 0.3,
        stall_steps: int = 20,
        noise: float = 0.1,
        gain: float = 10.0,
        extra_steps: int = 0,
    ) -> None:
        super().__init__(env)
        if isinstance(probability, bool) or not isinstance(probability, (int, float)) or not 0 <= probability <= 1:
            raise ValueError(f"ScriptedTakeover probability must be a share of episodes in [0, 1], got {probability!r}")
        if isinstance(stall_steps, bool) or not isinstance(stall_steps, (int, np.integer)) or stall_steps < 1:
            raise ValueError(f"ScriptedTakeover stall_steps must be a positive integer, got {stall_steps!r}")
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or not {"observation", "desired_goal"} <= set(space.spaces):
            raise ValueError(
                "ScriptedTakeover needs a FetchBlockConstruction env (a Dict observation with 'observation' and "
                f"'desired_goal'), got observation space {space}"
            )
        if isinstance(extra_steps, bool) or not isinstance(extra_steps, (int, np.integer)) or extra_steps < 0:
            raise ValueError(f"ScriptedTakeover extra_steps must be an integer >= 0, got {extra_steps!r}")
        self.extra_steps = int(extra_steps)
        self.probability = float(probability)
        self.stall_steps = int(stall_steps)
        table = float(getattr(env.unwrapped, "height_offset", TABLE_HEIGHT))
        self.script = PickAndPlaceScript(gain=gain, noise=noise, table_height=table)
        self._rng = np.random.default_rng()
        self.guided = False
        self.active = False
        self._obs: Optional[Dict[str, np.ndarray]] = None
        self._best = -np.inf
        self._since_best = 0
        self._overtime = 0

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[Any, Dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:  # a stream of its own: the env's starts stay what they are unwrapped
            self._rng = np.random.default_rng([seed, 0x5C21])
            self.script.seed(int(self._rng.integers(2**32)))
        self.guided = self.probability > 0 and bool(self._rng.uniform() < self.probability)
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
            info = {**info, EXECUTED_ACTION: np.asarray(action, dtype=np.float32), "scripted": True}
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
