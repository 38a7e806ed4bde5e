"""The objective of a trial (train, evaluate, report to the pruner) and what counts as a
diverged trial."""

from __future__ import annotations

import math
import re
import shutil
import socket
from typing import Any, Dict, List, Mapping, Optional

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

        merged = samplers.apply(params, self.base.resolved)
        overrides = {**self.args.hyperparams, **{k: merged[k] for k in samplers.changed_keys(params)}}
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

        from sb3_blocks.training.curriculum import evaluate
        from sb3_blocks.training.trainer import start

        params = samplers.sample(trial, self.base.space, self.base.resolved)
        trainer = start(self.train_args(trial, params))
        trial.set_user_attr("run_dir", str(trainer.run_dir))
        trial.set_user_attr("host", socket.gethostname())  # run folders stay on the machine that ran them
        reason: List[str] = []
        n_evaluations = [0]

        def report(trainer: Any, result: Dict[str, float]) -> Optional[bool]:
            n_evaluations[0] += 1
            step = int(trainer.model.num_timesteps)
            diverged = divergence_reason(trainer.model, result)
            if diverged:
                reason.append(f"diverged at step {step}: {diverged}")
                return False
            value = trainer.stage + result["success_rate"]
            trial.report(value, n_evaluations[0])
            if trial.should_prune():
                reason.append(
                    f"{self.args.pruner} pruner at evaluation {n_evaluations[0]} (step {step}): value {value:.3f}"
                )
                return False
            return None

        trainer.evaluation_hooks.append(report)
        try:
            trainer.run()
        except Exception as error:
            diverged = divergence_error(error) or divergence_reason(trainer.model)
            if diverged is None:
                raise
            reason.append(f"diverged at step {int(trainer.model.num_timesteps)}: {diverged}")
        finally:
            shutil.rmtree(trainer.run_dir / "checkpoints", ignore_errors=True)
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
            env = trainer.make_eval_env()
            try:
                success = evaluate(trainer.model, env, self.args.eval_episodes)["success_rate"]
            finally:
                env.close()
        return float(trainer.stage + success)
