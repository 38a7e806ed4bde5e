"""Curricula over environments (Azize 2021, sections 5.3, 6.3, 7.2.4) and the callback that
advances them.

A curriculum file (YAML)::

    threshold: 0.9            # success rate (deterministic policy) that ends a stage
    eval_episodes: 20         # K episodes per evaluation
    eval_freq: 10000          # env steps between evaluations
    keep_replay_buffer: true  # carry the buffer over when the observation space allows
    env_kwargs: {max_blocks: 4}          # for every stage (padding: one space for all)
    stages:
      - name: 1 block, stack False
        env: FetchBlockConstruction_1Blocks_IncrementalReward_..._SingletowerCase-v1
        env_kwargs: {p_start_in_gripper: 0.5}   # training env only
        eval_env: ...          # optional, default: env (with the curriculum's env_kwargs)

Any key but ``stages`` is optional.  A one-stage file whose env draws the number of blocks
per episode (``1to{B}Blocks``) is the diversified batching of Azize 2021 (section 5.4).  A run without a
curriculum is a single stage that never advances.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, Dict, List, Optional

import numpy as np
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_blocks.envs import parse_env_id
from sb3_blocks.evaluation.media import write_video
from sb3_blocks.evaluation.suite import run_episodes
from sb3_blocks.training.config import ConfigError

CURRICULUM_KEYS = ("threshold", "eval_episodes", "eval_freq", "keep_replay_buffer", "env_kwargs", "stages")
STAGE_KEYS = ("name", "env", "env_kwargs", "eval_env", "eval_env_kwargs")


@dataclasses.dataclass
class Stage:
    """One environment of a curriculum.

    :param env: env id to train on
    :param name: a label for logs (default: the env id)
    :param env_kwargs: constructor arguments of the training env
    :param eval_env: env id to evaluate on (default: ``env``)
    :param eval_env_kwargs: constructor arguments of the evaluation env
    """

    env: str
    name: str = ""
    env_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)
    eval_env: Optional[str] = None
    eval_env_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self.name = self.name or self.env
        self.eval_env = self.eval_env or self.env


@dataclasses.dataclass
class Curriculum:
    """Stages and the rule that advances them.

    :param stages: the environments, easiest first
    :param threshold: success rate that ends a stage (``None``: never advance)
    :param eval_episodes: episodes per evaluation
    :param eval_freq: env steps between evaluations
    :param keep_replay_buffer: keep the buffer across stages whose observation spaces match
    """

    stages: List[Stage]
    threshold: Optional[float] = 0.9
    eval_episodes: int = 20
    eval_freq: int = 10_000
    keep_replay_buffer: bool = True

    def __post_init__(self) -> None:
        if not self.stages:
            raise ConfigError("a curriculum needs at least one stage")
        if self.threshold is not None and not 0.0 < self.threshold <= 1.0:
            raise ConfigError(f"curriculum threshold must be in (0, 1], got {self.threshold}")
        if self.eval_episodes < 1 or self.eval_freq < 1:
            raise ConfigError("curriculum eval_episodes and eval_freq must be >= 1")

    @classmethod
    def single(cls, env: str, env_kwargs: Dict[str, Any], eval_env_kwargs: Dict[str, Any], **kwargs: Any) -> Curriculum:
        """A run without a curriculum: one stage that never advances."""
        stage = Stage(env=env, env_kwargs=dict(env_kwargs), eval_env_kwargs=dict(eval_env_kwargs))
        return cls(stages=[stage], threshold=None, **kwargs)

    @classmethod
    def from_file(cls, path: str) -> Curriculum:
        """Read and validate a curriculum YAML file."""
        if not os.path.isfile(path):
            raise ConfigError(f"curriculum file not found: {path}")
        try:
            with open(path) as file:
                data = yaml.safe_load(file)
        except yaml.YAMLError as error:
            raise ConfigError(f"malformed YAML in curriculum {path}: {str(error).splitlines()[0]}") from error
        return cls.from_dict(data, path)

    @classmethod
    def from_dict(cls, data: Any, path: str = "curriculum") -> Curriculum:
        if not isinstance(data, dict) or not isinstance(data.get("stages"), list):
            raise ConfigError(f"{path} must be a mapping with a list of 'stages'")
        unknown = set(data) - set(CURRICULUM_KEYS)
        if unknown:
            raise ConfigError(f"unknown key(s) {sorted(unknown)} in {path}; valid: {', '.join(CURRICULUM_KEYS)}")
        common = dict(data.get("env_kwargs") or {})
        stages = []
        for i, raw in enumerate(data["stages"]):
            if not isinstance(raw, dict) or "env" not in raw:
                raise ConfigError(f"stage {i} of {path} must be a mapping with an 'env' id")
            unknown = set(raw) - set(STAGE_KEYS)
            if unknown:
                raise ConfigError(
                    f"unknown key(s) {sorted(unknown)} in stage {i} of {path}; valid: {', '.join(STAGE_KEYS)}"
                )
            try:
                parse_env_id(raw["env"])
                if raw.get("eval_env"):
                    parse_env_id(raw["eval_env"])
            except ValueError as error:
                raise ConfigError(f"stage {i} of {path}: {error}") from error
            stages.append(
                Stage(
                    env=raw["env"],
                    name=str(raw.get("name", "")),
                    env_kwargs={**common, **(raw.get("env_kwargs") or {})},
                    eval_env=raw.get("eval_env"),
                    eval_env_kwargs={**common, **(raw.get("eval_env_kwargs") or {})},
                )
            )
        options = {k: data[k] for k in ("threshold", "eval_episodes", "eval_freq", "keep_replay_buffer") if k in data}
        return cls(stages=stages, **options)

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)


def evaluate(model: Any, env: VecEnv, n_episodes: int) -> Dict[str, float]:
    """Success rate, mean return and mean length of ``n_episodes`` deterministic episodes."""
    successes: List[float] = []

    def record(local: Dict[str, Any], _: Dict[str, Any]) -> None:
        if local["done"]:
            successes.append(float(local["info"].get("is_success", 0.0)))

    returns, lengths = evaluate_policy(
        model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True, callback=record
    )
    return {
        "success_rate": float(np.mean(successes)) if successes else 0.0,
        "mean_reward": float(np.mean(returns)),
        "mean_ep_length": float(np.mean(lengths)),
    }


class CurriculumCallback(BaseCallback):
    """Evaluates the current stage every ``eval_freq`` env steps; logs ``eval/success_rate``,
    ``eval/mean_reward`` and ``curriculum/stage``; saves the best model; stops ``learn()``
    when the success rate reaches the threshold, so that the trainer advances the stage.
    Also triggers periodic checkpoints.

    :param trainer: the object that owns the run (``eval_env``, ``on_evaluation``,
        ``save_checkpoint``, ``curriculum``)
    :param save_freq: env steps between checkpoints (0: only at stage ends and the end)
    """

    def __init__(self, trainer: Any, save_freq: int = 0, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.trainer = trainer
        self.save_freq = save_freq
        self.advance = False
        self._last_eval: Optional[int] = None
        self._last_save: Optional[int] = None

    def _on_training_start(self) -> None:
        self.advance = False
        if self._last_eval is None:
            self._last_eval = self.trainer.last_eval_step
        if self._last_save is None:
            self._last_save = self.num_timesteps

    def _on_step(self) -> bool:
        curriculum = self.trainer.curriculum
        assert self._last_eval is not None and self._last_save is not None
        if self.num_timesteps - self._last_eval >= curriculum.eval_freq:
            self._last_eval = self.num_timesteps
            result = evaluate(self.model, self.trainer.eval_env, curriculum.eval_episodes)
            self.logger.record("eval/success_rate", result["success_rate"])
            self.logger.record("eval/mean_reward", result["mean_reward"])
            self.logger.record("eval/mean_ep_length", result["mean_ep_length"])
            self.logger.record("curriculum/stage", self.trainer.stage)
            self.logger.dump(self.num_timesteps)
            if not self.trainer.on_evaluation(result):
                return False  # a hook ended the run
            if curriculum.threshold is not None and result["success_rate"] >= curriculum.threshold:
                self.advance = True
                return False
        if self.save_freq and self.num_timesteps - self._last_save >= self.save_freq:
            self._last_save = self.num_timesteps
            self.trainer.save_checkpoint()
        return True


def record_video(model: Any, make_env: Callable[[], Any], path: str, seed: int = 0, max_steps: int = 1000) -> str:
    """Run one deterministic episode on ``make_env()`` (an ``rgb_array`` env) into an mp4, with
    the evaluation's episode runner and video writer."""
    env = make_env()
    frames: List[Any] = []
    try:
        run_episodes(model, env, 1, seed, frames=frames, max_steps=max_steps)
    finally:
        env.close()
    return write_video(frames, path, fps=env.metadata.get("render_fps", 25))
