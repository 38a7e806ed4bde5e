"""The objective of a trial (train, evaluate, report to the pruner) and what counts as a
diverged trial."""

from __future__ import annotations

import math
import re
import shutil
import socket
from typing import Any, List, Mapping, Optional

from stable_baselines3.common.callbacks import BaseCallback

from sb3_blocks.tuning import samplers
from sb3_blocks.tuning.config import Base, Log, TuneArgs, study_dir

# ------------------------------------------------------------------ divergence
_NAN_PATTERN = re.compile(r"\bnan\b|\binf\b|invalid values|not finite|non-finite", re.IGNORECASE)


def divergence_error(error: BaseException) -> Optional[str]:
    """The reason, if ``error`` is what a diverging network raises (torch distributions with
    NaN parameters raise a ``ValueError`` naming the invalid values); else ``None``.

    :param error: an exception raised during ``learn``
    """
    if isinstance(error, (ValueError, RuntimeError, FloatingPointError)) and _NAN_PATTERN.search(str(error)):
        first = str(error).strip().splitlines()[0]
        return f"{type(error).__name__}: {first[:300]}"
    return None


def divergence_reason(model: Any, result: Optional[Mapping[str, float]] = None) -> Optional[str]:
    """Why ``model`` has diverged (a non-finite weight, entropy coefficient or evaluation), or
    ``None`` while everything is finite.

    :param model: an SB3 model
    :param result: an evaluation result (``success_rate``, ``mean_reward``, ...)
    """
    import torch

    for key, value in (result or {}).items():
        if not math.isfinite(float(value)):
            return f"evaluation {key} is {value}"
    policy = getattr(model, "policy", None)
    if policy is not None:
        for name, parameter in policy.named_parameters():
            if not torch.isfinite(parameter).all():
                return f"non-finite weights in {name}"
    log_ent_coef = getattr(model, "log_ent_coef", None)
    if isinstance(log_ent_coef, torch.Tensor) and not torch.isfinite(log_ent_coef).all():
        return "non-finite entropy coefficient"
    return None


# -------------------------------------------------------------- trial reports
class TrialReportCallback(BaseCallback):
    """The pruning hook of a trial, as the ``callback_after_eval`` of every stage's
    :class:`~sb3_blocks.training.curriculum.CurriculumCallback` (rl-zoo3's
    ``TrialEvalCallback`` does the same inside its ``EvalCallback``).

    After each evaluation it reports ``stage + success rate`` to the trial (step: the
    evaluation's index) and ends training, with :attr:`reason` set, when the model has
    diverged or the pruner prunes the trial.

    :param trial: the Optuna trial
    :param pruner: the pruner's name (for the reason)
    """

    def __init__(self, trial: Any, pruner: str) -> None:
        super().__init__()
        self.trial = trial
        self.pruner = pruner
        self.n_evaluations = 0
        #: Why the trial was stopped, or None.
        self.reason: Optional[str] = None

    def _on_step(self) -> bool:
        evaluation: Any = self.parent
        assert evaluation is not None, "TrialReportCallback runs as a CurriculumCallback's callback_after_eval"
        self.n_evaluations += 1
        step = int(self.num_timesteps)
        result = {"success_rate": evaluation.last_success_rate, "mean_reward": evaluation.last_mean_reward}
        diverged = divergence_reason(self.model, result)
        if diverged:
            self.reason = f"diverged at step {step}: {diverged}"
            return False
        value = evaluation.trainer.stage + evaluation.last_success_rate
        self.trial.report(value, self.n_evaluations)
        if self.trial.should_prune():
            self.reason = f"{self.pruner} pruner at evaluation {self.n_evaluations} (step {step}): value {value:.3f}"
            return False
        return True


# ------------------------------------------------------------------- objective


class Objective:
    """One trial: sample, train with evaluations reported to the pruner, return the objective.

    :param args: the sweep's arguments
    :param base: the base configuration
    :param log: where a line about the trial goes
    """

    def __init__(self, args: TuneArgs, base: Base, log: Log) -> None:
        self.args = args
        self.base = base
        self.log = log
        self.folder = study_dir(args, base)

    def train_args(self, trial: Any, params: Mapping[str, Any]) -> Any:
        """The :class:`~sb3_blocks.training.TrainArgs` of a trial.

        :param trial: the Optuna trial (its number names the run folder)
        :param params: the sampled parameters
        """
        from sb3_blocks.training import TrainArgs
        from sb3_blocks.training.curriculum import STAGE_HYPERPARAMS

        merged = samplers.apply(params, self.base.resolved)
        changed = samplers.changed_keys(params)
        overrides = {**self.args.hyperparams, **{k: merged[k] for k in changed}}
        # a sampled setting that a curriculum stage sets too (e.g. its learning_rate) must win
        # there as well, or the trial would not train with what it reports
        stage_overrides = {k: merged[k] for k in changed if k in STAGE_HYPERPARAMS}
        return TrainArgs(
            algo=self.args.algo,
            env=self.args.env,
            curriculum=self.args.curriculum,
            n_timesteps=self.base.n_timesteps,
            log_folder=str(self.folder / "trials" / f"trial_{trial.number:04d}"),
            seed=self.args.seed,
            device=self.args.device,
            conf_file=self.base.conf_file,
            hyperparams=overrides,
            stage_hyperparams=stage_overrides if self.args.curriculum else {},
            network=self.args.network,
            env_kwargs=dict(self.args.env_kwargs),
            eval_freq=self.base.eval_freq,
            eval_episodes=self.args.eval_episodes,
            save_freq=0,
            keep_checkpoints=1,
            verbose=max(0, self.args.verbose - 1),
        )

    def __call__(self, trial: Any) -> float:
        import optuna

        from sb3_blocks.envs.registration import build_env
        from sb3_blocks.evaluation.suite import run_episodes
        from sb3_blocks.training.trainer import start

        params = samplers.sample(trial, self.base.space, self.base.resolved)
        trainer = start(self.train_args(trial, params))
        trial.set_user_attr("run_dir", str(trainer.run_dir))
        trial.set_user_attr("host", socket.gethostname())  # run folders stay on the machine that ran them
        reason: List[str] = []
        report = TrialReportCallback(trial, self.args.pruner)
        trainer.callback_after_eval = report
        try:
            trainer.run()
        except Exception as error:
            diverged = divergence_error(error) or divergence_reason(trainer.model)
            if diverged is None:
                raise
            reason.append(f"diverged at step {int(trainer.model.num_timesteps)}: {diverged}")
        finally:
            shutil.rmtree(trainer.run_dir / "checkpoints", ignore_errors=True)
        if report.reason:
            reason.insert(0, report.reason)
        if not reason:  # the steps after the last evaluation may have diverged too
            diverged = divergence_reason(trainer.model)
            if diverged:
                reason.append(f"diverged by step {int(trainer.model.num_timesteps)}: {diverged}")
        if reason:
            trial.set_user_attr("pruned_reason", reason[0])
            raise optuna.TrialPruned(reason[0])
        evaluations = trainer.history[trainer.stage]["evaluations"]
        if evaluations:
            success = float(evaluations[-1]["success_rate"])
        else:  # e.g. a curriculum stage that began at the last step
            stage = trainer.current
            env = build_env(stage.eval_env or stage.env, **stage.eval_env_kwargs)
            try:
                episodes = run_episodes(trainer.model, env, self.args.eval_episodes, seed=self.args.seed)
            finally:
                env.close()
            success = sum(episode.success for episode in episodes) / max(1, len(episodes))
        return float(trainer.stage + success)
