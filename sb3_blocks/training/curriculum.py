"""Curricula over environments (Azize 2021, sections 5.3, 6.3, 7.2.4) and the callback that
advances them.

A curriculum file (YAML)::

    threshold: 0.9            # success rate (deterministic policy) that ends a stage
    eval_episodes: 20         # K episodes per evaluation
    eval_freq: 10000          # env steps between evaluations
    confirm_episodes: 200     # optional: at an evaluation that reaches the threshold, this many
                              # more episodes; the stage passes on the pooled K + 200
    keep_replay_buffer: true  # carry the buffer over (same space, or a padded one with more slots)
    ema_horizon: 20000        # optional: evaluate an EMA of the weights over ~this many env steps
    env_kwargs: {max_blocks: 4}          # for every stage (padding: one space for all)
    stages:
      - name: 1 block, stack False
        env: FetchBlockConstruction_1Blocks_IncrementalReward_..._SingletowerCase-v1
        env_kwargs: {p_start_in_gripper: 0.5}   # training env only
        eval_env: ...          # optional, default: env (with the curriculum's env_kwargs)
        hyperparams: {train_freq: 2}            # optional, this stage's steps only
        env_wrapper:           # optional, training env only (rl-zoo3's format)
          - sb3_blocks.envs.wrappers.ScriptedTakeover: {probability: 0.3}
        max_steps: 150000      # optional: go on to the next stage after this many env steps
        threshold: 0.95        # optional: this stage's own threshold (default: the curriculum's)

Any key but ``stages`` is optional.  A one-stage file whose env draws the number of blocks
per episode (``1to{B}Blocks``) is the diversified batching of Azize 2021 (section 5.4).  A run without a
curriculum is a single stage that never advances.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from contextlib import nullcontext
from typing import Any, Dict, List, Optional

import numpy as np
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_blocks.envs import parse_env_id
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.ema import check_horizon
from sb3_blocks.training.env_wrappers import parse_wrappers

#: The options of a curriculum (every key of its file but ``env_kwargs`` and ``stages``).
CURRICULUM_OPTIONS = (
    "threshold",
    "eval_episodes",
    "eval_freq",
    "keep_replay_buffer",
    "ema_horizon",
    "confirm_episodes",
)
CURRICULUM_KEYS = (*CURRICULUM_OPTIONS, "env_kwargs", "stages")
STAGE_KEYS = (
    "name",
    "env",
    "env_kwargs",
    "eval_env",
    "eval_env_kwargs",
    "hyperparams",
    "max_steps",
    "threshold",
    "env_wrapper",
)
#: Algorithm settings a stage may change for its own steps (``hyperparams``), with the check
#: each value must pass; the others shape the model and stay the run's.
STAGE_HYPERPARAMS = {
    "train_freq": "a positive integer (env steps between updates)",
    "gradient_steps": "a positive integer",
    "batch_size": "a positive integer",
    "learning_rate": "a positive number",
    "gamma": "a number in (0, 1]",
}
#: The settings that take a real number (the others take a whole one).
REAL_STAGE_HYPERPARAMS = ("learning_rate", "gamma")


def check_stage_hyperparams(values: Any, where: str) -> Dict[str, Any]:
    """``values`` as a stage's ``hyperparams`` (whole numbers as ``int``, the real ones as
    ``float``), or a :class:`ConfigError` that names ``where`` and what to fix."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: hyperparams must be a mapping, e.g. {{train_freq: 2}}")
    unknown = sorted(set(values) - set(STAGE_HYPERPARAMS))
    if unknown:
        raise ConfigError(
            f"{where}: hyperparams {unknown} cannot change per stage; valid: {', '.join(STAGE_HYPERPARAMS)}"
        )
    for key, value in values.items():
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        fits = number and (key in REAL_STAGE_HYPERPARAMS or float(value).is_integer()) and value > 0
        if not fits or (key == "gamma" and value > 1):
            raise ConfigError(f"{where}: hyperparams {key} must be {STAGE_HYPERPARAMS[key]}, got {value!r}")
    return {key: float(value) if key in REAL_STAGE_HYPERPARAMS else int(value) for key, value in values.items()}


@dataclasses.dataclass
class Stage:
    """One environment of a curriculum.

    :param env: env id to train on
    :param name: a label for logs (default: the env id)
    :param env_kwargs: constructor arguments of the training env
    :param eval_env: env id to evaluate on (default: ``env``)
    :param eval_env_kwargs: constructor arguments of the evaluation env
    :param hyperparams: algorithm settings for this stage's steps only
        (:data:`STAGE_HYPERPARAMS`: ``train_freq``, ``gradient_steps``, ``batch_size``,
        ``learning_rate``, ``gamma``); a stage without one uses the run's value.  A new
        ``gamma`` changes the scale of what the critics must learn (about ``r / (1 - gamma)``
        for a steady reward ``r``) from the stage's first update
    :param max_steps: env steps after which the stage ends whatever its success (it ends
        earlier if it passes the threshold); ``None``: only the threshold ends it.  A stage
        that prepares the next rather than being an end in itself, e.g. partial stacks
        before the standard start (Azize 2021, section 6.3, added stages where a transition
        was too hard)
    :param threshold: success rate that ends this stage, in (0, 1]; ``None``: the
        curriculum's.  A stage that goes on training an env an earlier stage passed (e.g. a
        larger batch and a lower learning rate once 2 blocks stack) needs a higher one, or the
        curriculum's would end it at its first evaluation
    :param env_wrapper: gymnasium wrappers of the training env, in rl-zoo3's ``env_wrapper``
        format (:mod:`sb3_blocks.training.env_wrappers`), e.g. a
        :class:`~sb3_blocks.envs.wrappers.ScriptedTakeover`; ``None``: none.  Evaluations
        never see them
    """

    env: str
    name: str = ""
    env_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)
    eval_env: Optional[str] = None
    eval_env_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)
    hyperparams: Dict[str, Any] = dataclasses.field(default_factory=dict)
    max_steps: Optional[int] = None
    threshold: Optional[float] = None
    env_wrapper: Any = None

    def __post_init__(self) -> None:
        self.name = self.name or self.env
        parse_wrappers(self.env_wrapper, f"stage {self.name!r}")
        self.eval_env = self.eval_env or self.env
        steps = self.max_steps
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
            raise ConfigError(f"stage {self.name!r}: max_steps must be a positive integer (env steps), got {steps!r}")
        rate = self.threshold
        if rate is not None:
            if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0.0 < rate <= 1.0:
                raise ConfigError(
                    f"stage {self.name!r}: threshold must be a success rate in (0, 1] "
                    f"(omit it for the curriculum's), got {rate!r}"
                )
            self.threshold = float(rate)


@dataclasses.dataclass
class Curriculum:
    """Stages and the rule that advances them.

    :param stages: the environments, easiest first
    :param threshold: success rate that ends a stage (``None``: never advance)
    :param eval_episodes: episodes per evaluation
    :param eval_freq: env steps between evaluations
    :param keep_replay_buffer: keep the buffer across stages whose observation spaces match,
        or whose next space is padded to more block slots (the buffer is widened,
        :mod:`sb3_blocks.training.slots`)
    :param ema_horizon: env steps ``H`` of an exponential moving average of the policy's
        weights, restarted at each stage's start, that the evaluations judge in place of the
        weights themselves (the threshold, ``best_model.zip`` and the stage models are then the
        average's; training never sees it: :mod:`sb3_blocks.training.ema`); ``None``: off
    :param confirm_episodes: ``C`` more deterministic episodes, on the same evaluation env and
        weights, after an evaluation whose ``eval_episodes`` reach the stage's threshold: the
        stage passes only if the success rate of all ``eval_episodes + C`` episodes reaches
        it, so that one lucky evaluation does not end a stage (a policy that succeeds in 0.86
        of episodes reaches 0.9 on 100 in about one evaluation in six; on 300, in about one in
        forty).  The extra episodes cost time only at evaluations that reach the threshold;
        0 (default): no confirmation
    """

    stages: List[Stage]
    threshold: Optional[float] = 0.9
    eval_episodes: int = 20
    eval_freq: int = 10_000
    keep_replay_buffer: bool = True
    ema_horizon: Optional[float] = None
    confirm_episodes: int = 0

    def __post_init__(self) -> None:
        if not self.stages:
            raise ConfigError("a curriculum needs at least one stage")
        if self.threshold is not None and not 0.0 < self.threshold <= 1.0:
            raise ConfigError(f"curriculum threshold must be in (0, 1], got {self.threshold}")
        if self.eval_episodes < 1 or self.eval_freq < 1:
            raise ConfigError("curriculum eval_episodes and eval_freq must be >= 1")
        if self.ema_horizon is not None:
            try:
                self.ema_horizon = check_horizon(self.ema_horizon, "curriculum ema_horizon", " (omit it for no EMA)")
            except ValueError as error:
                raise ConfigError(str(error)) from error
        confirm: Any = self.confirm_episodes
        if isinstance(confirm, float) and confirm.is_integer():  # 2e2 in YAML is a float
            confirm = self.confirm_episodes = int(confirm)
        if isinstance(confirm, bool) or not isinstance(confirm, int) or confirm < 0:
            raise ConfigError(
                "curriculum confirm_episodes must be a whole number of episodes >= 0 "
                f"(0: no confirmation), got {confirm!r}"
            )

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
            max_steps = raw.get("max_steps")
            if isinstance(max_steps, float) and max_steps.is_integer():  # 1.5e5 in YAML is a float
                max_steps = int(max_steps)
            stages.append(
                Stage(
                    env=raw["env"],
                    name=str(raw.get("name", "")),
                    env_kwargs={**common, **(raw.get("env_kwargs") or {})},
                    eval_env=raw.get("eval_env"),
                    eval_env_kwargs={**common, **(raw.get("eval_env_kwargs") or {})},
                    hyperparams=check_stage_hyperparams(raw.get("hyperparams") or {}, f"stage {i} of {path}"),
                    max_steps=max_steps,
                    threshold=raw.get("threshold"),
                    env_wrapper=raw.get("env_wrapper"),
                )
            )
        options = {key: data[key] for key in CURRICULUM_OPTIONS if key in data}
        return cls(stages=stages, **options)

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)

    def threshold_of(self, stage: Stage) -> Optional[float]:
        """The success rate that ends ``stage``: its own ``threshold``, else the curriculum's
        (``None``: no evaluation ends it)."""
        return self.threshold if stage.threshold is None else stage.threshold


class CurriculumCallback(EvalCallback):
    """SB3's :class:`~stable_baselines3.common.callbacks.EvalCallback` on the current stage's
    evaluation env, which ends the stage at its threshold (the stage's, else the curriculum's).

    Every ``eval_freq`` env steps after the run's last evaluation (so a resumed run keeps its
    schedule) it runs ``eval_episodes`` deterministic episodes and logs ``eval/mean_reward``,
    ``eval/mean_ep_length``, ``eval/success_rate`` and ``curriculum/stage``; appends them to the
    run's ``evaluations.npz`` (SB3's and rl-zoo3's file: timesteps, per-episode returns,
    lengths and successes of every evaluation of the run, across stages and resumptions); then
    has the trainer record it (stage history, best model); then calls ``callback_after_eval``
    (which may read :attr:`last_success_rate` from its ``parent`` and stop the run by
    returning False, e.g. an Optuna pruner); and stops ``learn()`` with :attr:`advance` set
    when the success rate reaches the threshold.  With the curriculum's ``confirm_episodes``
    C, an evaluation that reaches the threshold is followed by C more episodes before it is
    recorded, and the stage passes only if all of them together reach it
    (``eval/confirmed_success_rate``; the stage history's evaluation has
    ``confirm_episodes`` and ``confirmed_success_rate``; ``evaluations.npz`` keeps the
    ``eval_episodes`` of each evaluation).  SB3's best-by-return model is not written:
    the trainer keeps the best by (stage, success, return).  Also writes the periodic
    checkpoints, and stops ``learn()`` with :attr:`advance` set when the stage has spent its
    ``max_steps`` (:attr:`ended_by` says which rule ended it).  With the trainer's ``ema``
    (the curriculum's ``ema_horizon``) it folds each step's weights into the average and
    evaluates the average, swapped in for the evaluation and its records.

    :param trainer: the object that owns the run (``eval_env``, ``curriculum``, ``n_envs``,
        ``last_eval_step``, ``run_dir``, ``on_evaluation``, ``save_checkpoint``,
        ``stage_end_step``, ``ema``)
    :param save_freq: env steps between checkpoints (0: only at stage ends and the end)
    :param callback_after_eval: called after every evaluation; False ends the run
    :param verbose: SB3 verbosity
    """

    def __init__(
        self,
        trainer: Any,
        save_freq: int = 0,
        callback_after_eval: Optional[BaseCallback] = None,
        verbose: int = 0,
    ) -> None:
        curriculum = trainer.curriculum
        super().__init__(
            trainer.eval_env,
            # never None, so that EvalCallback always calls _on_event after an evaluation
            callback_after_eval=callback_after_eval or CallbackList([]),
            n_eval_episodes=curriculum.eval_episodes,
            eval_freq=max(1, curriculum.eval_freq // trainer.n_envs),
            log_path=str(trainer.run_dir),
            deterministic=True,
            verbose=verbose,
            warn=False,
        )
        self.trainer = trainer
        self.save_freq = save_freq
        #: Whether the last ``learn()`` stopped because the stage ended.
        self.advance = False
        #: What ended it: ``"threshold"`` or ``"max_steps"`` (``None`` while it runs).
        self.ended_by: Optional[str] = None
        #: Success rate of the last evaluation.
        self.last_success_rate = 0.0
        #: Whether ``callback_after_eval`` ended the run.
        self.stopped_by_callback = False
        self._last_save: Optional[int] = None
        self._load_evaluations()

    def _load_evaluations(self) -> None:
        """Continue the run's ``evaluations.npz``: its evaluations up to the trainer's last
        one (later ones belong to steps after the checkpoint, which are done again).  A file
        of another number of episodes per evaluation (``--eval-episodes`` changed on resume)
        cannot be continued (its arrays are per episode): it is kept as
        ``evaluations_until_step_<step>.npz`` and a new one begins."""
        assert self.log_path is not None
        path = self.log_path + ".npz"
        if not os.path.exists(path):
            return
        with np.load(path) as data:
            if data["results"].shape[1:] != (self.n_eval_episodes,):
                kept = f"{self.log_path}_until_step_{self.trainer.last_eval_step}.npz"
                warnings.warn(
                    f"{path} has {data['results'].shape[1]} episodes per evaluation, this run "
                    f"{self.n_eval_episodes}: kept as {kept}, a new one begins",
                    stacklevel=2,
                )
                data.close()
                os.replace(path, kept)
                return
            keep = data["timesteps"] <= self.trainer.last_eval_step
            self.evaluations_timesteps = data["timesteps"][keep].tolist()
            self.evaluations_results = data["results"][keep].tolist()
            self.evaluations_length = data["ep_lengths"][keep].tolist()
            if "successes" in data:
                self.evaluations_successes = data["successes"][keep].tolist()

    def _init_callback(self) -> None:
        with warnings.catch_warnings():  # a SubprocVecEnv trains, a DummyVecEnv evaluates: intended
            warnings.filterwarnings("ignore", "Training and eval env are not of the same type")
            super()._init_callback()

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self.advance = False
        self.ended_by = None
        # EvalCallback evaluates when n_calls % eval_freq == 0: count from the last evaluation.
        self.n_calls = (self.num_timesteps - self.trainer.last_eval_step) // self.model.n_envs
        if self._last_save is None:
            self._last_save = self.num_timesteps

    def _on_step(self) -> bool:
        ema = self.trainer.ema
        if ema is not None:
            ema.update(self.model.n_envs)
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.logger.record("curriculum/stage", self.trainer.stage)  # dumped with the evaluation
            with ema.swapped_in() if ema is not None else nullcontext():
                if not super()._on_step():
                    return False
        assert self._last_save is not None
        if self.save_freq and self.num_timesteps - self._last_save >= self.save_freq:
            self._last_save = self.num_timesteps
            self.trainer.save_checkpoint()
        end = self.trainer.stage_end_step
        if end is not None and self.num_timesteps >= end:
            self.advance, self.ended_by = True, "max_steps"
            return False
        return True

    def _on_event(self) -> bool:
        """After each evaluation (EvalCallback calls it): confirmation, record,
        ``callback_after_eval``, threshold."""
        successes = [float(success) for success in self._is_success_buffer]
        self.last_success_rate = float(np.mean(successes)) if successes else 0.0
        result = {
            "success_rate": self.last_success_rate,
            "mean_reward": self.last_mean_reward,
            "mean_ep_length": float(np.mean(self.evaluations_length[-1])),
        }
        threshold = self.trainer.curriculum.threshold_of(self.trainer.current)
        passed = threshold is not None and self.last_success_rate >= threshold
        extra = self.trainer.curriculum.confirm_episodes
        if passed and extra:
            confirmed = float(np.mean(successes + self._confirm(extra)))
            result.update(confirm_episodes=extra, confirmed_success_rate=confirmed)
            self.logger.record("eval/confirmed_success_rate", confirmed)
            self.logger.dump(self.num_timesteps)
            passed = confirmed >= threshold
        self.trainer.on_evaluation(result)
        if not super()._on_event():
            self.stopped_by_callback = True
            return False
        if passed:
            self.advance, self.ended_by = True, "threshold"
            return False
        return True

    def _confirm(self, n_episodes: int) -> List[float]:
        """The successes of ``n_episodes`` more deterministic episodes on the evaluation env
        (its episodes go on from the evaluation's: new starts), with the weights evaluated."""
        kept, self._is_success_buffer = self._is_success_buffer, []
        try:
            evaluate_policy(
                self.model,
                self.eval_env,
                n_eval_episodes=n_episodes,
                deterministic=True,
                callback=self._log_success_callback,
                warn=False,
            )
            return [float(success) for success in self._is_success_buffer]
        finally:
            self._is_success_buffer = kept
