"""One training run: configuration -> envs -> model -> curriculum loop -> checkpoints.

:func:`train` is what ``python -m sb3_blocks.train`` calls; a Python script can call it
with a :class:`TrainArgs` too.  A run folder holds::

    config.yml            resolved configuration (file, then overrides), never rewritten
    stage_history.json    step at which each stage began / ended, every evaluation
    monitor/<step>_stage<k>/<rank>.monitor.csv   episodes (with is_success)
    logs/                 SB3 scalars (progress.csv, kept across --resume; tensorboard events)
    checkpoints/step_*/   full state (see sb3_blocks.training.checkpoint)
    best_model.zip        best evaluation so far (highest success rate, then return)
    stages/stage<k>.zip   the model that passed stage k, kept (checkpoints are pruned)
    model.zip             the final model
    ema_model.zip         with the curriculum's ema_horizon: the final model with the
                          moving average of its weights (best_model.zip and stages/ then
                          hold the average too: it is what the evaluations judged)
    videos/               with save_video: one deterministic episode per finished stage
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import re
import shutil
import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple, Type, cast

import gymnasium as gym
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.envs.ids import parse_env_id
from sb3_blocks.envs.registration import build_env
from sb3_blocks.evaluation.suite import record_video
from sb3_blocks.models.algorithms import algorithms
from sb3_blocks.models.graph import block_slots
from sb3_blocks.resources import config_file, hyperparams_dir
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.config import (
    ConfigError,
    check_keys,
    load_file,
    network_of,
    plain,
    require_env_id,
    resolve,
    select_entry,
    with_network,
)
from sb3_blocks.training.curriculum import (
    STAGE_HYPERPARAMS,
    Curriculum,
    CurriculumCallback,
    Stage,
    check_stage_hyperparams,
)
from sb3_blocks.training.ema import PolicyEMA
from sb3_blocks.training.env_wrappers import wrapper_class
from sb3_blocks.training.logs import run_logger
from sb3_blocks.training.population import PopulationAveraging
from sb3_blocks.training.progress import DEFAULT_INTERVAL, ProgressCallback
from sb3_blocks.training.slots import widen_buffer, widening_problem
from sb3_blocks.training.warm_start import (
    distill_from,
    hand_over,
    load_buffer,
    replay_buffer_path,
    start_from,
    trained_agent_path,
    transfer_state,
)

#: The folder of the default config files: a checkout's top-level ``hyperparams/``, else
#: the copy installed with the package (see :mod:`sb3_blocks.resources`).
HYPERPARAMS_DIR = hyperparams_dir()

#: The model a run started with ``distill_steps`` saves right after distillation.
DISTILLED_FILE = "distilled_model.zip"
#: The default curriculum, relative to :data:`HYPERPARAMS_DIR`.
DEFAULT_CURRICULUM = "curriculum/paper.yml"


@dataclasses.dataclass
class TrainArgs:
    """Arguments of a training run (the CLI's flags, with rl-zoo3's names).

    :param algo: ``sac`` (default), ``td3`` or ``tqc`` (with sb3-contrib); on resume, the run's
    :param env: env id to train on (no curriculum); default: the curriculum's stages
    :param n_timesteps: env steps to train (default: the config's ``n_timesteps``); with
        ``resume``, steps to train beyond the checkpoint
    :param log_folder: runs go to ``log_folder/algo/<name>_<k>``
    :param seed: random seed of the model and the envs
    :param device: ``auto``, ``cpu`` or ``cuda``
    :param conf_file: hyperparameter file (YAML or Python); default ``hyperparams/<algo>.yml``
        (a checkout's, else the installed package's: see :mod:`sb3_blocks.resources`).  Strings
        in it such as ``"dict(net_arch=[64])"`` are evaluated as Python expressions, and a
        ``.py`` file is executed, as in rl-zoo3: use only config files you trust
    :param hyperparams: overrides of the config entry (the run's values; a stage's own
        ``hyperparams`` replace them during that stage)
    :param stage_hyperparams: settings of :data:`~sb3_blocks.training.curriculum.STAGE_HYPERPARAMS`
        (``train_freq``, ``gradient_steps``, ``batch_size``, ``learning_rate``, ``gamma``) that
        replace every stage's own, e.g. ``{"learning_rate": 1e-4}`` to run a curriculum at
        another learning rate without copying its file.  A new run records them in the
        curriculum of its ``config.yml``; given on ``resume``, they apply from the resumed step
        on and later resumes keep them (the checkpoint's state holds them)
    :param network: relational core of the graph policy (``gatv2``, ``deepset``, ``mhsa``,
        ``graph_network``, ``mlp``; see :mod:`sb3_blocks.models`), set in the entry's
        ``policy_kwargs.features_extractor_kwargs`` with its other ``policy_kwargs`` kept;
        default: the entry's
    :param env_kwargs: overrides of the training envs' constructor arguments
    :param n_envs: parallel training envs (``SubprocVecEnv`` above 1)
    :param eval_freq: env steps between evaluations (default: the curriculum's)
    :param eval_episodes: episodes per evaluation (default: the curriculum's)
    :param confirm_episodes: the curriculum's ``confirm_episodes`` (more episodes after an
        evaluation that reaches the threshold; the stage passes on all of them together; 0:
        none) for this run; a new run records it in its ``config.yml``, a resumed one applies
        it to that resume only (as ``eval_episodes``); default: the curriculum's
    :param save_freq: env steps between checkpoints (0: only at stage ends and at the end)
    :param keep_checkpoints: checkpoints kept
    :param tensorboard_log: tensorboard root (default: the run's ``logs/``)
    :param progress: show SB3's progress bar (the status lines of ``verbose`` 1 stay on)
    :param progress_interval: seconds of wall time between status lines at ``verbose`` >= 1
        (steps, steps per second, episodes, rolling training success, stage, ETA; see
        :class:`~sb3_blocks.training.progress.ProgressCallback`); 0 prints one per step
    :param curriculum: curriculum file; default (no ``env``) ``hyperparams/curriculum/paper.yml``
        (looked up as ``conf_file`` is)
    :param resume: a run folder to continue
    :param trained_agent: a saved model (``.zip``), or the name of a pretrained model (see
        :func:`sb3_blocks.pretrained_models`), whose policy, optimizers and alpha the new run
        starts from (rl-zoo3's ``-i``); its replay buffer and step count are not taken over:
        the run counts its own steps from 0.  A model zip is a pickle: load only trusted ones
    :param replay_buffer: a replay buffer the new run starts with (rl-zoo3's ``-i`` loads the
        ``replay_buffer.pkl`` beside the agent; here it is asked for): a ``replay_buffer.pkl``, a
        checkpoint folder, or a run folder (its latest complete checkpoint).  Its observation and
        action spaces must be the first stage's, and a HER buffer relabels its stored episodes
        with this run's reward; its unfinished last episode is ended there.  Not with ``resume``,
        which loads the run's own buffer.  A pickle: load only trusted ones
    :param distill_steps: with ``trained_agent`` and ``replay_buffer``: instead of loading the
        trained agent's weights, distil its actor and critics into this run's networks for
        this many gradient steps on the buffer's batches
        (:mod:`~sb3_blocks.training.distillation`), then train from there; for networks the
        saved weights do not fit (another graph-network width, core or depth).  The distilled
        model is saved as ``distilled_model.zip`` in the run folder.  0 (default): off
    :param distill_lr: Adam's initial step size for ``distill_steps`` (decayed linearly to a
        tenth)
    :param start_stage: index of the curriculum stage the run begins with (the earlier ones
        are recorded as skipped in the stage history)
    :param save_video: write an mp4 of the deterministic policy at each stage end
    :param ema_horizon: the curriculum's ``ema_horizon`` (env steps of the moving average of
        the weights that evaluations judge; :mod:`sb3_blocks.training.ema`) for this run, a new
        or a resumed one (later resumes keep it); default: the curriculum's, or on resume the
        run's last one
    :param population: the folders of runs trained side by side with this one, toward whose
        mean it pulls its weights (:mod:`sb3_blocks.training.population`); empty: none.  Kept
        in the run's checkpoints: a resumed run goes on with them unless given others
    :param population_every: env steps between pulls: a multiple of ``save_freq``
    :param population_weight: the share of the way to the mean each pull goes, in (0, 1]
    :param population_wait: seconds a pull waits for the other runs to reach its step
    :param verbose: 0 quiet, 1 progress lines (events and a status line every
        ``progress_interval`` seconds), 2 also SB3's own output
    """

    algo: Optional[str] = None
    env: Optional[str] = None
    n_timesteps: Optional[int] = None
    log_folder: str = "logs"
    seed: int = 0
    device: str = "auto"
    conf_file: Optional[str] = None
    hyperparams: Dict[str, Any] = dataclasses.field(default_factory=dict)
    stage_hyperparams: Dict[str, Any] = dataclasses.field(default_factory=dict)
    network: Optional[str] = None
    env_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)
    n_envs: Optional[int] = None
    eval_freq: Optional[int] = None
    eval_episodes: Optional[int] = None
    confirm_episodes: Optional[int] = None
    save_freq: int = 50_000
    keep_checkpoints: int = 2
    tensorboard_log: Optional[str] = None
    progress: bool = False
    progress_interval: float = DEFAULT_INTERVAL
    curriculum: Optional[str] = None
    resume: Optional[str] = None
    trained_agent: Optional[str] = None
    replay_buffer: Optional[str] = None
    distill_steps: int = 0
    distill_lr: float = 1e-3
    start_stage: int = 0
    save_video: bool = False
    ema_horizon: Optional[float] = None
    population: List[str] = dataclasses.field(default_factory=list)
    population_every: int = 10_000
    population_weight: float = 0.5
    population_wait: float = 600.0
    verbose: int = 1


def next_run_dir(log_folder: str, algo: str, name: str) -> Path:
    """``log_folder/algo/name_<k>`` with ``k`` one above the largest existing (rl-zoo3 style)."""
    root = Path(log_folder) / algo
    pattern = re.compile(rf"^{re.escape(name)}_(\d+)$")
    taken = [int(m.group(1)) for p in root.glob(f"{name}_*") if (m := pattern.match(p.name))] if root.is_dir() else []
    return root / f"{name}_{max(taken, default=0) + 1}"


class Trainer:
    """Owns one run: its envs, its model, the curriculum state and the checkpoints."""

    def __init__(
        self,
        args: TrainArgs,
        run_dir: Path,
        algo_class: Type[BaseAlgorithm],
        algo_kwargs: Dict[str, Any],
        curriculum: Curriculum,
        n_envs: int,
        total_timesteps: int,
        state: Optional[Dict[str, Any]] = None,
    ) -> None:
        self.args = args
        self.run_dir = run_dir
        self.algo_class = algo_class
        self.algo_kwargs = algo_kwargs
        self.curriculum = curriculum
        self.n_envs = n_envs
        self.total_timesteps = total_timesteps
        state = state or {}
        self.stage: int = state.get("stage", 0)
        self.history: List[Dict[str, Any]] = state.get("history", [])
        self.last_eval_step: int = state.get("last_eval_step", 0)
        self.best: Optional[List[float]] = state.get("best")
        self.model: Any = None
        #: Called after every evaluation (each stage's :class:`CurriculumCallback` gets it as
        #: ``callback_after_eval``; its ``parent`` is that callback); returning False ends the
        #: run (e.g. an Optuna pruner).  See :attr:`stopped_by_callback`.
        self.callback_after_eval: Optional[BaseCallback] = None
        self.stopped_by_callback = False
        #: What ended the last stage's ``learn()``: ``"threshold"``, ``"max_steps"`` or ``None``.
        self.stage_ended_by: Optional[str] = None
        #: The signal that interrupted the run (``signal.SIGINT`` or ``signal.SIGTERM``), else
        #: None; see :attr:`interrupted`.
        self.interrupted_by: Optional[int] = None
        self._checkpoint_step: Optional[int] = None
        self.env: Optional[VecEnv] = None
        self.eval_env: Optional[VecEnv] = None
        #: The moving average of the policy's weights that evaluations judge (the
        #: curriculum's ``ema_horizon``), else None; made by :meth:`run` or :func:`resume`.
        self.ema: Optional[PolicyEMA] = None

    # ------------------------------------------------------------------ envs
    @property
    def current(self) -> Stage:
        return self.curriculum.stages[self.stage]

    def make_train_env(self, num_timesteps: int) -> VecEnv:
        stage = self.current
        monitor_dir = self.run_dir / "monitor" / f"{num_timesteps:012d}_stage{self.stage}"
        wrap = wrapper_class(stage.env_wrapper, f"stage {self.stage} ({stage.name})")
        return make_vec_env(
            lambda **kw: build_env(stage.env, **kw) if wrap is None else wrap(build_env(stage.env, **kw)),
            n_envs=self.n_envs,
            seed=self.args.seed + 7919 * self.stage + num_timesteps,
            env_kwargs=dict(stage.env_kwargs),
            monitor_dir=str(monitor_dir),
            monitor_kwargs={"info_keywords": ("is_success",)},
            vec_env_cls=SubprocVecEnv if self.n_envs > 1 else DummyVecEnv,
        )

    def make_eval_env(self) -> VecEnv:
        stage = self.current
        assert stage.eval_env is not None
        env = make_vec_env(
            lambda **kw: build_env(stage.eval_env, **kw),  # type: ignore[arg-type]
            n_envs=1,
            seed=self.args.seed + 104_729 + 7919 * self.stage,
            env_kwargs=dict(stage.eval_env_kwargs),
        )
        return env

    def _open_envs(self) -> None:
        self.env = self.make_train_env(self.model.num_timesteps if self.model is not None else 0)
        self.eval_env = self.make_eval_env()

    def close(self) -> None:
        for env in (self.env, self.eval_env):
            if env is not None:
                env.close()

    # ----------------------------------------------------------------- model
    def new_model(self, env: VecEnv) -> BaseAlgorithm:
        kwargs = dict(self.algo_kwargs)
        policy = kwargs.pop("policy")
        return self.algo_class(
            policy, env, seed=self.args.seed, device=self.args.device, verbose=max(0, self.args.verbose - 1), **kwargs
        )

    def set_logger(self, resumed_at: Optional[int] = None) -> None:
        """Give the model its logger (``progress.csv`` and tensorboard in ``logs/``); a
        resumed run passes the checkpoint's step, so that ``progress.csv`` keeps its rows."""
        formats = ["csv", "tensorboard"]
        if self.args.verbose >= 2:
            formats.append("stdout")
        folder = self.args.tensorboard_log or str(self.run_dir / "logs")
        self.model.set_logger(run_logger(folder, formats, resumed_at))

    # ----------------------------------------------------------- run state
    def state(self) -> Dict[str, Any]:
        return {
            "stage": self.stage,
            "env_id": self.current.env,
            "history": self.history,
            "total_timesteps": self.total_timesteps,
            "last_eval_step": self.last_eval_step,
            "best": self.best,
            # a horizon given on resume (--ema-horizon) is not in config.yml: the next resume reads it here
            "ema_horizon": None if self.ema is None else self.ema.horizon,
            "population": self._population_settings(),
            # settings given with --stage-params on resume are not in config.yml: later resumes read them here
            "stage_hyperparams": dict(self.args.stage_hyperparams),
        }

    def _population_settings(self) -> Optional[Dict[str, Any]]:
        if not self.args.population:
            return None
        return {
            "runs": [str(run) for run in self.args.population],
            "every": self.args.population_every,
            "weight": self.args.population_weight,
            "wait": self.args.population_wait,
        }

    def population_callback(self) -> Optional[PopulationAveraging]:
        """The callback that pulls the weights toward the population's (``population``), else
        None (see :func:`check_population`)."""
        return population_averaging(self.args, self.run_dir, before_pull=lambda: self.save_checkpoint(force=False))

    def save_checkpoint(self, force: bool = True) -> Optional[Path]:
        """Write a checkpoint (unless ``force`` is False and one exists for this step)."""
        if not force and self._checkpoint_step == self.model.num_timesteps:
            return None
        extra = {} if self.ema is None else {ckpt.EMA_FILE: self._save_ema_model}
        path = ckpt.save_checkpoint(
            self.run_dir, self.model, self.state(), keep=self.args.keep_checkpoints, extra=extra
        )
        self._checkpoint_step = self.model.num_timesteps
        self._log(f"checkpoint {path.name}")
        return path

    def _write_history(self) -> None:
        ckpt.write_json_atomic(self.run_dir / "stage_history.json", self.history)

    def _begin_stage(self) -> None:
        if len(self.history) <= self.stage:
            self.history.append(
                {
                    "stage": self.stage,
                    "name": self.current.name,
                    "env": self.current.env,
                    "started_at_step": int(self.model.num_timesteps),
                    "completed_at_step": None,
                    "success_rate": None,
                    "evaluations": [],
                }
            )
            self._write_history()

    @property
    def interrupted(self) -> bool:
        """True when Ctrl-C (``KeyboardInterrupt``) or SIGTERM ended the run; the run then still
        writes a checkpoint and ``model.zip`` at the step it reached, as a finished one does."""
        return self.interrupted_by is not None

    @property
    def stage_end_step(self) -> Optional[int]:
        """The env step at which the current stage ends by its ``max_steps`` (``None``: only
        its threshold ends it), counted from the stage's start as the stage history records
        it, so that a resumed run ends the stage at the same step."""
        if self.current.max_steps is None:
            return None
        return int(self.history[self.stage]["started_at_step"]) + self.current.max_steps

    def _apply_stage_hyperparams(self) -> None:
        """Give the model the current stage's ``hyperparams`` and, for the settings it leaves
        alone, the run's values (an earlier stage may have changed them)."""
        defaults = algo_defaults(self.algo_class)
        values = {}
        for key in STAGE_HYPERPARAMS:
            value = self.current.hyperparams.get(key, self.algo_kwargs.get(key, defaults[key]))
            values[key] = tuple(value) if isinstance(value, list) else value
        model = self.model
        model.train_freq = values["train_freq"]
        model._convert_train_freq()
        model.gradient_steps = values["gradient_steps"]
        model.batch_size = values["batch_size"]
        model.learning_rate = values["learning_rate"]
        model._setup_lr_schedule()
        model.gamma = values["gamma"]
        if self.current.hyperparams:
            settings = ", ".join(f"{key} {value}" for key, value in self.current.hyperparams.items())
            self._log(f"stage {self.stage} trains with {settings}")

    def on_evaluation(self, result: Dict[str, float]) -> None:
        """Record an evaluation in the stage history; keep the best model."""
        step = int(self.model.num_timesteps)
        self.last_eval_step = step
        entry = self.history[self.stage]
        entry["evaluations"].append({"step": step, **result})
        entry["success_rate"] = result["success_rate"]
        score = [self.stage, result["success_rate"], result["mean_reward"]]
        if self.best is None or score > self.best:
            self.best = score
            self._save_model(self.run_dir / "best_model.zip")
        self._write_history()
        confirmed = ""
        if "confirmed_success_rate" in result:
            episodes = self.curriculum.eval_episodes + result["confirm_episodes"]
            confirmed = f", {result['confirmed_success_rate']:.3f} of {episodes} with the confirmation"
        self._log(
            f"step {step}: stage {self.stage} ({self.current.name}) success {result['success_rate']:.2f} "
            f"return {result['mean_reward']:.1f}{confirmed}"
        )

    def _log(self, message: str) -> None:
        if self.args.verbose >= 1:
            print(f"[sb3_blocks.train] {message}", flush=True)

    def _log_recomputed(self, changed: int, size: int) -> None:
        """Say how many of a carried buffer's stored rewards this stage's reward changed."""
        if changed:
            self._log(f"replay buffer: {changed} of {size} stored rewards recomputed under this env's reward")

    # ------------------------------------------------------------ the loop
    def _advance(self) -> bool:
        """Finish the current stage; switch to the next.  False when the curriculum is done."""
        entry = self.history[self.stage]
        entry["completed_at_step"] = int(self.model.num_timesteps)
        entry["ended_by"] = self.stage_ended_by
        self._write_history()
        if self.stage_ended_by == "max_steps":
            self._log(f"stage {self.stage} ({self.current.name}) ends after its max_steps {self.current.max_steps}")
        self._save_stage_model()
        if self.args.save_video:
            self.save_video()
        if self.stage + 1 >= len(self.curriculum.stages):
            self._log(f"curriculum complete at step {self.model.num_timesteps}")
            return False
        self.stage += 1
        self._log(f"advancing to stage {self.stage}: {self.current.name}")
        old_env, old_eval = self.env, self.eval_env
        self._open_envs()
        assert self.env is not None
        buffer = self.model.replay_buffer
        same_spaces = (
            self.env.observation_space == self.model.observation_space
            and self.env.action_space == self.model.action_space
        )
        # The buffer carries over into the same spaces, or (HER) into more padded block slots.
        widen = (
            not same_spaces
            and isinstance(buffer, HerReplayBuffer)
            and self.env.action_space == self.model.action_space
            and widening_problem(buffer.observation_space, self.env.observation_space) is None
        )
        keep = self.curriculum.keep_replay_buffer and (same_spaces or widen)
        if same_spaces:
            self.model.set_env(self.env)
        else:
            model: Any = self.new_model(self.env)
            transfer_state(self.model, model)
            model.set_logger(self.model.logger)
            self.model = model
        if keep:
            if widen:
                widen_buffer(buffer, self.env.observation_space)
                self._log(f"replay buffer widened to {block_slots(self.env.observation_space)[0]} block slots")
            if isinstance(buffer, HerReplayBuffer):
                self._log_recomputed(hand_over(buffer, self.env), buffer.size())
            self.model.replay_buffer = buffer
        else:
            if same_spaces:
                self._fresh_buffer()
            self._delay_learning()
        for env in (old_env, old_eval):
            if env is not None:
                env.close()
        self._begin_stage()
        self._apply_stage_hyperparams()
        if self.ema is not None:  # a new task: the average starts again from here
            self.ema.reset(self.model.policy)
        self.save_checkpoint()
        return True

    def _save_model(self, path: Path, average: bool = False) -> None:
        """Save the model zip at ``path`` atomically (a temporary name beside it, renamed);
        with ``average`` and an :attr:`ema`, with the average in place of the weights."""
        path.parent.mkdir(exist_ok=True)
        tmp = path.with_name(f".{path.stem}.tmp.zip")
        if average and self.ema is not None:
            self._save_ema_model(tmp)
        else:
            self.model.save(tmp)
        os.replace(tmp, path)

    def _save_stage_model(self) -> None:
        """Keep the model that passed the current stage as ``stages/stage<k>.zip`` (with an
        EMA, the average, which the evaluations judged): the checkpoints that hold it are
        pruned as the next stage goes on."""
        self._save_model(self.run_dir / "stages" / f"stage{self.stage}.zip", average=True)

    def _save_ema_model(self, path: Path) -> None:
        """Save the model with the EMA of its weights in place of them at ``path``."""
        assert self.ema is not None
        with self.ema.swapped_in():
            self.model.save(path)

    def _start_ema(self) -> None:
        """Make :attr:`ema` from the curriculum's ``ema_horizon`` if the run has none yet (a
        new run, or a resumed one that had none): it starts at the current weights."""
        horizon = self.curriculum.ema_horizon
        if horizon is not None and self.ema is None:
            self.ema = PolicyEMA(self.model.policy, horizon)
            self._log(f"evaluating a moving average of the weights over {horizon:g} env steps, from here on")

    def _delay_learning(self) -> None:
        """An empty buffer must collect complete episodes before HER can sample from it: the
        run's ``learning_starts`` steps, and at least one episode of the new stage in every env."""
        starts = int(self.algo_kwargs.get("learning_starts", self.model.learning_starts))
        starts = max(starts, first_episode_steps(self.current.env, self.n_envs))
        self.model.learning_starts = self.model.num_timesteps + starts

    def _fresh_buffer(self) -> None:
        model = self.model
        kwargs = dict(model.replay_buffer_kwargs)
        if issubclass(model.replay_buffer_class, HerReplayBuffer):
            kwargs["env"] = model.env
        model.replay_buffer = model.replay_buffer_class(
            model.buffer_size,
            model.observation_space,
            model.action_space,
            device=model.device,
            n_envs=model.n_envs,
            optimize_memory_usage=model.optimize_memory_usage,
            **kwargs,
        )

    def save_video(self) -> Optional[str]:
        stage = self.current
        eval_env = stage.eval_env or stage.env
        path = self.run_dir / "videos" / f"stage{self.stage}_step{self.model.num_timesteps}.mp4"
        kwargs = {**stage.eval_env_kwargs, "render_mode": "rgb_array", "width": 320, "height": 320}
        try:
            out = record_video(self.model, lambda: build_env(eval_env, **kwargs), str(path), seed=self.args.seed)
        except Exception as error:  # a failing renderer must not lose a training run
            self._log(f"video not written: {type(error).__name__}: {error}")
            return None
        self._log(f"video {out}")
        return out

    def stage_callback(self) -> CurriculumCallback:
        """The evaluation callback of the current stage (on its evaluation env)."""
        return CurriculumCallback(self, save_freq=self.args.save_freq, callback_after_eval=self.callback_after_eval)

    def status_callback(self) -> Optional[ProgressCallback]:
        """The callback of the status lines (None below ``verbose`` 1), one for the whole run."""
        if self.args.verbose < 1:
            return None
        return ProgressCallback(
            self.total_timesteps,
            interval=self.args.progress_interval,
            stage=lambda: f"{self.stage} ({self.current.name})",
        )

    def run(self) -> Path:
        """Train until the budget is spent or the curriculum is complete."""
        self._begin_stage()
        self._apply_stage_hyperparams()
        self._start_ema()
        self._log(
            f"training {self.algo_class.__name__} in {self.run_dir}: stage {self.stage} ({self.current.name}), "
            f"step {self.model.num_timesteps} of {self.total_timesteps}, evaluating every "
            f"{self.curriculum.eval_freq} steps"
        )
        buffer = getattr(self.model, "replay_buffer", None)
        if buffer is not None and buffer.size() > 0:
            self._log(f"replay buffer holds {buffer.size()} transitions")
        status = self.status_callback()
        population = self.population_callback()
        if population is not None:
            self._log(
                f"population averaging with {', '.join(map(str, population.runs))} every {population.every} steps, "
                f"weight {population.weight:g}"
            )
        extra: List[BaseCallback] = [callback for callback in (population, status) if callback is not None]
        try:
            with self._sigterm_as_interrupt():
                self._train_stages(extra)
            self.save_checkpoint(force=False)
            self._save_model(self.run_dir / "model.zip")
            if self.ema is not None:
                self._save_model(self.run_dir / ckpt.EMA_FILE, average=True)
            if self.args.save_video and not self.interrupted and self.history[self.stage]["completed_at_step"] is None:
                self.save_video()
        finally:
            self.close()
        self._log(f"done at step {self.model.num_timesteps}: {self.run_dir}")
        return self.run_dir

    @contextmanager
    def _sigterm_as_interrupt(self) -> Iterator[None]:
        """While training, SIGTERM (``kill PID``, a scheduler's stop) ends the run as Ctrl-C does.

        Only in the main thread, where Python delivers signals; the previous handler comes back
        afterwards, so the run's own checkpoint is written without a second SIGTERM handled this way.
        """
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, frame: Any) -> None:
            self.interrupted_by = signum
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, previous)

    def _train_stages(self, extra: List[BaseCallback]) -> None:
        """Train stage after stage until the budget ends, the curriculum ends, a callback stops
        the run or it is interrupted; ``extra`` callbacks run after the stage's (which writes
        the checkpoints) at every step."""
        while self.model.num_timesteps < self.total_timesteps:
            remaining = self.total_timesteps - self.model.num_timesteps
            callback = self.stage_callback()
            callbacks: BaseCallback = CallbackList([callback, *extra]) if extra else callback
            try:
                self.model.learn(
                    remaining, callback=callbacks, reset_num_timesteps=False, progress_bar=self.args.progress
                )
            except KeyboardInterrupt:
                if self.interrupted_by is None:  # SIGTERM's handler has set it
                    self.interrupted_by = signal.SIGINT
                name = signal.Signals(self.interrupted_by).name
                self._log(f"interrupted at step {self.model.num_timesteps} ({name}): saving a checkpoint and model.zip")
                break
            self.stopped_by_callback = callback.stopped_by_callback
            self.stage_ended_by = callback.ended_by
            if not callback.advance or not self._advance():
                break


def population_averaging(
    args: TrainArgs, run_dir: Optional[Path] = None, before_pull: Optional[Callable[[], Any]] = None
) -> Optional[PopulationAveraging]:
    """The callback of ``args.population`` (:mod:`sb3_blocks.training.population`), else None.

    :param run_dir: the run's own folder, left out of the population
    :param before_pull: see :class:`~sb3_blocks.training.population.PopulationAveraging`
    :raises ConfigError: when it cannot work: no checkpoints (``save_freq`` 0), ``every`` not
        a multiple of ``save_freq``, or a bad ``every``, ``weight`` or ``wait``
    """
    if not args.population:
        return None
    every, save_freq = args.population_every, args.save_freq
    if save_freq < 1 or every % save_freq:
        raise ConfigError(
            f"--population-every ({every}) must be a multiple of --save-freq ({save_freq}): the runs "
            "average each other's checkpoints"
        )
    try:
        return PopulationAveraging(
            args.population,
            every=every,
            weight=args.population_weight,
            wait=args.population_wait,
            own_dir=run_dir,
            before_pull=before_pull,
            verbose=args.verbose,
        )
    except ValueError as error:
        raise ConfigError(str(error)) from error


def _split_hyperparams(args: TrainArgs, entry: Dict[str, Any], algo_class: Type[BaseAlgorithm]) -> Dict[str, Any]:
    hyperparams = with_network({**entry, **args.hyperparams}, args.network)
    check_keys(hyperparams, algo_class)
    return hyperparams


def _curriculum_for(args: TrainArgs, env_kwargs: Dict[str, Any], eval_env_kwargs: Dict[str, Any]) -> Curriculum:
    if args.env and args.curriculum:
        raise ConfigError("give either --env or --curriculum, not both")
    if args.env:
        require_env_id(args.env)
        curriculum = Curriculum.single(args.env, env_kwargs, eval_env_kwargs)
    else:
        curriculum = Curriculum.from_file(config_file(args.curriculum, DEFAULT_CURRICULUM))
        for stage in curriculum.stages:
            stage.env_kwargs = {**env_kwargs, **stage.env_kwargs, **args.env_kwargs}
            stage.eval_env_kwargs = {**eval_env_kwargs, **stage.eval_env_kwargs}
    _override_stage_hyperparams(curriculum, args.stage_hyperparams)
    _override_evaluation(curriculum, args)
    Curriculum.__post_init__(curriculum)
    return curriculum


def _override_stage_hyperparams(curriculum: Curriculum, overrides: Dict[str, Any]) -> Dict[str, Any]:
    """Replace every stage's ``hyperparams`` named in ``overrides`` (``--stage-params``);
    returns the checked overrides."""
    checked = check_stage_hyperparams(overrides, "--stage-params")
    for stage in curriculum.stages:
        stage.hyperparams = {**stage.hyperparams, **checked}
    return checked


def algo_defaults(algo_class: Type[BaseAlgorithm]) -> Dict[str, Any]:
    """The constructor defaults of ``algo_class``, each from the first class of its MRO that
    names it (a subclass taking ``**kwargs`` leaves them to SB3's class)."""
    defaults = {}
    for cls in reversed(algo_class.__mro__):
        for name, parameter in inspect.signature(cls).parameters.items():
            if parameter.default is not inspect.Parameter.empty:
                defaults[name] = parameter.default
    return defaults


def first_episode_steps(env_id: str, n_envs: int) -> int:
    """Env steps until every one of ``n_envs`` envs of ``env_id`` has finished an episode (0
    where the episode limit is unknown): HER samples only finished episodes."""
    try:
        limit: Optional[int] = parse_env_id(env_id).max_episode_steps
    except ValueError:
        try:
            limit = gym.spec(env_id).max_episode_steps
        except gym.error.Error:
            limit = None
    return n_envs * (limit or 0)


def _check_learning_starts(resolved: Dict[str, Any], algo_class: Type[BaseAlgorithm], env_id: str, n_envs: int) -> None:
    """A run that starts on an empty HER buffer must not train before every env has finished
    an episode (SB3 would fail at the first gradient step)."""
    buffer_class = resolved.get("replay_buffer_class")
    if not (isinstance(buffer_class, type) and issubclass(buffer_class, HerReplayBuffer)):
        return
    needed = first_episode_steps(env_id, n_envs)
    starts = int(resolved.get("learning_starts", algo_defaults(algo_class).get("learning_starts", 0)))
    if starts < needed:
        raise ConfigError(
            f"learning_starts {starts} is shorter than the first episode ({needed // n_envs} steps of {env_id} "
            f"x {n_envs} env(s)): HER cannot sample before an episode ends; "
            f"set -params learning_starts:{needed} or more"
        )


def stages_reading_info(curriculum: Curriculum) -> List[int]:
    """The stages whose training env computes rewards from each transition's info
    (``reward_reads_info``, e.g. ``held_penalty``, ``release_bonus``): a HER buffer must store infos for them."""
    reading = []
    for index, stage in enumerate(curriculum.stages):
        env = build_env(stage.env, **stage.env_kwargs)
        try:
            if getattr(env.unwrapped, "reward_reads_info", False):
                reading.append(index)
        finally:
            env.close()
    return reading


def _store_infos_if_read(resolved: Dict[str, Any], curriculum: Curriculum) -> Optional[str]:
    """Set ``copy_info_dict=True`` in a HER buffer's kwargs when a stage's reward reads
    infos (SB3's default, False, would relabel those stages with empty infos) or behaviour
    cloning reads which steps were demonstrated (``bc_coef > 0``); a config that sets it
    False then is an error.  Returns why the infos are stored, or None when nothing changed."""
    buffer_class = resolved.get("replay_buffer_class")
    if not (isinstance(buffer_class, type) and issubclass(buffer_class, HerReplayBuffer)):
        return None
    reading = stages_reading_info(curriculum)
    reasons = []
    if reading:
        reasons.append(
            f"stage {', '.join(map(str, reading))} computes rewards from each transition's info"
            " (held_penalty or release_bonus)"
        )
    if float(resolved.get("bc_coef") or 0) > 0:
        reasons.append("bc_coef > 0 reads which transitions were demonstrated from each transition's info")
    if not reasons:
        return None
    kwargs = dict(resolved.get("replay_buffer_kwargs") or {})
    if kwargs.get("copy_info_dict", True) is False:
        raise ConfigError(
            f"{reasons[0]}, but replay_buffer_kwargs sets copy_info_dict: false; remove it or set it true"
        )
    if kwargs.get("copy_info_dict"):
        return None
    kwargs["copy_info_dict"] = True
    resolved["replay_buffer_kwargs"] = kwargs
    return "; ".join(reasons)


def _override_evaluation(curriculum: Curriculum, args: TrainArgs) -> None:
    """Apply ``--eval-freq`` / ``--eval-episodes`` / ``--confirm-episodes`` /
    ``--ema-horizon`` (a new run's or a resumed one's; the callers then check the curriculum)."""
    if args.ema_horizon is not None:
        curriculum.ema_horizon = args.ema_horizon
    if args.eval_freq is not None:
        curriculum.eval_freq = args.eval_freq
    if args.eval_episodes is not None:
        curriculum.eval_episodes = args.eval_episodes
    if args.confirm_episodes is not None:
        curriculum.confirm_episodes = args.confirm_episodes


#: Keys of a resolved entry that configure the run, not the algorithm.
RUN_KEYS = ("n_timesteps", "n_envs", "env_kwargs", "eval_env_kwargs")


def _split_run_keys(resolved: Dict[str, Any]) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    """``(algorithm keyword arguments, run keys)`` of a resolved entry (the policy defaults
    to SB3's ``MultiInputPolicy``)."""
    run = {key: resolved.pop(key) for key in RUN_KEYS if key in resolved}
    resolved.setdefault("policy", "MultiInputPolicy")
    return resolved, run


def _check_distillation(args: TrainArgs, trained_agent: Optional[Path], replay_buffer: Optional[Path]) -> None:
    steps, rate = args.distill_steps, args.distill_lr
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ConfigError(f"--distill-steps must be an integer >= 0 (0: off), got {steps!r}")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate < float("inf"):
        raise ConfigError(f"--distill-lr must be a number > 0, got {rate!r}")
    if steps and (trained_agent is None or replay_buffer is None):
        raise ConfigError("--distill-steps distils the model given with -i on the states of --replay-buffer: give both")


def start(args: TrainArgs) -> Trainer:
    """Validate everything, then create the run folder and the model."""
    algos = algorithms()
    args = dataclasses.replace(args, algo=args.algo or "sac")
    if args.algo not in algos:
        raise ConfigError(f"unknown algo {args.algo!r}; valid: {', '.join(sorted(algos))}")
    algo_class = algos[args.algo]
    population_averaging(args)  # its settings are checked before anything is made
    conf_file = config_file(args.conf_file, f"{args.algo}.yml")
    data = load_file(conf_file)
    stages = (
        [args.env]
        if args.env
        else [s.env for s in Curriculum.from_file(config_file(args.curriculum, DEFAULT_CURRICULUM)).stages]
    )
    if not 0 <= args.start_stage < len(stages):
        raise ConfigError(
            f"--start-stage {args.start_stage} is out of range: the curriculum has {len(stages)} stage(s), "
            f"0 to {len(stages) - 1}"
        )
    trained_agent = trained_agent_path(args.trained_agent)
    replay_buffer = replay_buffer_path(args.replay_buffer)
    _check_distillation(args, trained_agent, replay_buffer)
    hyperparams = _split_hyperparams(args, select_entry(data, stages[args.start_stage], conf_file), algo_class)
    resolved, run_keys = _split_run_keys(resolve(hyperparams, algo_class))
    n_timesteps = int(args.n_timesteps if args.n_timesteps is not None else run_keys.get("n_timesteps", 100_000))
    if n_timesteps < 1:
        raise ConfigError(f"n_timesteps must be >= 1, got {n_timesteps}")
    n_envs = int(args.n_envs or run_keys.get("n_envs", 1))
    env_kwargs = {**run_keys.get("env_kwargs", {}), **args.env_kwargs}
    eval_env_kwargs = run_keys.get("eval_env_kwargs", {})
    curriculum = _curriculum_for(args, env_kwargs, eval_env_kwargs)
    if replay_buffer is None:
        _check_learning_starts(resolved, algo_class, curriculum.stages[args.start_stage].env, n_envs)
    reading_info = _store_infos_if_read(resolved, curriculum)
    get_device(args.device)  # fails early on an unknown device string
    name = curriculum.stages[0].env if args.env else Path(args.curriculum or DEFAULT_CURRICULUM).stem
    run_dir = next_run_dir(args.log_folder, args.algo, name)

    skipped: List[Dict[str, Any]] = [
        {
            "stage": index,
            "name": stage.name,
            "env": stage.env,
            "started_at_step": None,
            "completed_at_step": None,
            "success_rate": None,
            "evaluations": [],
            "skipped": True,
        }
        for index, stage in enumerate(curriculum.stages[: args.start_stage])
    ]
    state = {"stage": args.start_stage, "history": skipped}
    trainer = Trainer(args, run_dir, algo_class, resolved, curriculum, n_envs, n_timesteps, state)
    if reading_info:
        trainer._log(f"replay buffer stores every transition's info (copy_info_dict): {reading_info}")
    # A fresh folder of our own: if building the envs or the model fails, remove it again.
    run_dir.mkdir(parents=True, exist_ok=False)
    try:
        trainer._open_envs()
        assert trainer.env is not None
        trainer.model = trainer.new_model(trainer.env)
        if trained_agent is not None and not args.distill_steps:
            taken = start_from(trainer.model, trained_agent, algo_class, args.device)
            if taken:
                trainer._log(taken)
        if replay_buffer is not None:
            trainer._log_recomputed(load_buffer(trainer.model, replay_buffer), trainer.model.replay_buffer.size())
        if trained_agent is not None and args.distill_steps:
            trainer._log(f"distilling {trained_agent} into this run's networks for {args.distill_steps} steps")
            report = distill_from(
                trainer.model, trained_agent, algo_class, args.device, args.distill_steps, args.distill_lr, trainer._log
            )
            trainer._log(report.line())
            trainer.model.save(run_dir / DISTILLED_FILE)
    except Exception:
        trainer.close()
        shutil.rmtree(run_dir, ignore_errors=True)
        raise
    config = {
        "algo": args.algo,
        "env": args.env,
        "curriculum": plain(curriculum.to_dict()),
        "conf_file": conf_file,
        "hyperparams": plain(hyperparams),
        "n_timesteps": n_timesteps,
        "n_envs": n_envs,
        "seed": args.seed,
        "device": args.device,
        "env_kwargs": plain(env_kwargs),
        "eval_env_kwargs": plain(eval_env_kwargs),
        "save_freq": args.save_freq,
        "keep_checkpoints": args.keep_checkpoints,
        "trained_agent": None if trained_agent is None else str(trained_agent),
        "replay_buffer": None if replay_buffer is None else str(replay_buffer),
        "distill_steps": args.distill_steps,
        "distill_lr": args.distill_lr,
        "start_stage": args.start_stage,
    }
    with open(run_dir / "config.yml", "w") as file:
        yaml.safe_dump(config, file, sort_keys=False)
    trainer.set_logger()
    return trainer


def resume(args: TrainArgs) -> Trainer:
    """Reopen a run folder at its latest complete checkpoint: the newest one whose files
    match the SHA-256 hashes of its manifest (see :mod:`sb3_blocks.training.checkpoint`).

    Security: the checkpoint's model zip and replay buffer are pickles, and loading them runs
    the code they hold; the hashes show that the files are intact, not who wrote them, so
    resume only runs you trust.

    :param args: the run's arguments (``resume`` is the run folder)
    :raises ConfigError: for a missing or foreign run folder, or flags that contradict the run
    :raises CheckpointError: when no complete checkpoint fits
    """
    run_dir = Path(args.resume or "")
    if args.replay_buffer is not None:
        raise ConfigError("--replay-buffer starts a new run; --resume loads the run's own buffer")
    if args.distill_steps:
        raise ConfigError("--distill-steps starts a new run; --resume continues the run's own networks")
    if not run_dir.is_dir():
        raise ConfigError(f"resume folder not found: {run_dir}")
    config_path = run_dir / "config.yml"
    if not config_path.is_file():
        raise ConfigError(f"{run_dir} is not a run folder (no config.yml)")
    try:
        with open(config_path) as file:
            config = yaml.safe_load(file)
        # config.yml holds the resolved curriculum (every stage's env kwargs merged): read it back.
        curriculum = Curriculum.from_dict(config["curriculum"], str(config_path))
    except (yaml.YAMLError, KeyError, TypeError) as error:
        raise ConfigError(f"{config_path} is corrupt: {error}") from error
    if args.env and args.env != config.get("env"):
        raise ConfigError(f"{run_dir} was trained on {config.get('env') or 'a curriculum'}, not {args.env}")
    if args.algo and args.algo != config["algo"]:
        raise ConfigError(f"{run_dir} was trained with {config['algo']}, not {args.algo}")
    trained_network = network_of(config["hyperparams"])
    if args.network is not None and args.network != trained_network:
        raise ConfigError(
            f"{run_dir} was trained with network {trained_network}, not {args.network} "
            "(a resumed run keeps its network)"
        )
    algo_class = algorithms()[config["algo"]]
    path = ckpt.latest_checkpoint(run_dir)
    if path is None:
        raise ckpt.CheckpointError(f"no complete checkpoint in {run_dir / 'checkpoints'}")
    state = ckpt.read_state(path)
    if state.get("ema_horizon") is not None:
        curriculum.ema_horizon = state["ema_horizon"]  # the run's last horizon; --ema-horizon overrides it
    _override_evaluation(curriculum, args)
    Curriculum.__post_init__(curriculum)  # the overrides pass the checks a new run's do
    # the stage settings earlier resumes gave (in the checkpoint's state), then this one's
    stage_hyperparams = _override_stage_hyperparams(
        curriculum, {**(state.get("stage_hyperparams") or {}), **args.stage_hyperparams}
    )
    resolved, _ = _split_run_keys(resolve(config["hyperparams"], algo_class))
    trainer_args = dataclasses.replace(
        args,
        algo=config["algo"],
        seed=config["seed"],
        save_freq=config["save_freq"],
        keep_checkpoints=config["keep_checkpoints"],
        stage_hyperparams=stage_hyperparams,
    )
    population = state.get("population")
    if population and not args.population:  # the run's population goes on (--population gives another)
        trainer_args = dataclasses.replace(
            trainer_args,
            population=list(population["runs"]),
            population_every=population["every"],
            population_weight=population["weight"],
            population_wait=population["wait"],
        )
    population_averaging(trainer_args, run_dir)
    manifest = ckpt.read_manifest(path, verify=False)
    total = state["total_timesteps"] if args.n_timesteps is None else manifest["num_timesteps"] + args.n_timesteps
    trainer = Trainer(trainer_args, run_dir, algo_class, resolved, curriculum, config["n_envs"], total, state)
    env = trainer.make_train_env(manifest["num_timesteps"])
    try:
        model: Any = algo_class.load(path / ckpt.MODEL_FILE, env=env, device=args.device)
    except ValueError as error:
        env.close()
        raise ckpt.CheckpointError(f"checkpoint {path} does not fit stage {trainer.stage}'s env: {error}") from error
    if (path / ckpt.BUFFER_FILE).is_file():
        model.load_replay_buffer(path / ckpt.BUFFER_FILE)
    trainer.model = model
    trainer.env = env
    if curriculum.ema_horizon is not None and (path / ckpt.EMA_FILE).is_file():
        trainer.ema = PolicyEMA(model.policy, curriculum.ema_horizon)
        _, params, _ = load_from_zip_file(path / ckpt.EMA_FILE, device=model.device, load_data=False)
        try:
            if params is None or "policy" not in params:
                raise ValueError(f"{ckpt.EMA_FILE} holds no policy weights")
            trainer.ema.load_policy_state(cast(Dict[str, Any], params["policy"]))  # SB3 types it as a Tensor
        except ValueError as error:
            env.close()
            raise ckpt.CheckpointError(f"checkpoint {path}: {error}") from error
    trainer.eval_env = trainer.make_eval_env()
    trainer.set_logger(resumed_at=model.num_timesteps)
    trainer._log(f"resumed {run_dir} at step {model.num_timesteps} (stage {trainer.stage}), budget {total}")
    return trainer


def make_trainer(args: TrainArgs) -> Trainer:
    """The trainer of a new run, or of the run ``args.resume`` names (not yet started)."""
    return resume(args) if args.resume else start(args)


def train(args: TrainArgs) -> Path:
    """Run (or resume) a training run; returns its folder."""
    return make_trainer(args).run()
