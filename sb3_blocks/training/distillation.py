r"""Distil a trained squashed-Gaussian agent (SAC, TQC) into networks of another architecture.

Function-preserving widening (:mod:`sb3_blocks.models.widening`) reaches wider MLP heads
only; a change inside the graph network (its ``embed_dim``, heads, rounds, another core)
changes the function.  Distillation fits the new (*student*) networks to the trained
(*teacher*) ones instead, on the states of a replay buffer, before any RL update:

.. math::

    L = \underbrace{\frac{1}{B}\sum_b \mathrm{KL}\big(\mathcal N(\mu_T(s_b), \sigma_T(s_b))
        \,\|\, \mathcal N(\mu_S(s_b), \sigma_S(s_b))\big)}_{\text{actor}}
      + \underbrace{\frac{1}{B}\sum_b \sum_j \big(Q^S_j(s_b, a_b) - Q^T_j(s_b, a_b)\big)^2}_{\text{critics}}

with the Gaussians those of the actors before the ``tanh`` squashing (so the squashed
policies match too), :math:`s_b` the buffer's sampled observations (HER-relabelled goals
included, as SAC's batches), and :math:`a_b` for each sample one of: the stored action, an
action drawn from the teacher's policy, or a uniform random action (a third each), so that
each student critic :math:`j` matches the teacher's critic :math:`j` (TQC: each quantile)
around the policy and away from it.  The learning rate decays linearly to a tenth over the
steps (Adam).

Afterwards the target critics are copies of the student critics, the entropy coefficient
(and its optimizer's state) is the teacher's, and the node normalisers' running statistics
are the teacher's (copied before, frozen during distillation).  The student's own actor and
critic optimizers stay fresh: their moments are of RL gradients, which distillation has
none of.

:func:`distill` does it for two models in memory; ``python -m sb3_blocks.train -i MODEL
--replay-buffer BUFFER --distill-steps K`` does it for a new run (see
:class:`~sb3_blocks.training.trainer.TrainArgs`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Dict, Optional, Tuple

import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from torch import Tensor

from sb3_blocks.models.teacher import gaussian_kl


@dataclasses.dataclass(frozen=True)
class DistillationReport:
    """What :func:`distill` did.

    :param steps: gradient steps taken
    :param actor_kl: mean actor KL (nats per sample) over the first / last ``window`` steps
    :param critic_mse: mean squared Q difference (summed over critics) over the first / last
        ``window`` steps
    :param statistics: tensors of running statistics copied from the teacher
    :param seconds: wall time of the steps
    """

    steps: int
    actor_kl: Tuple[float, float]
    critic_mse: Tuple[float, float]
    statistics: int
    seconds: float

    def line(self) -> str:
        """One line for a run's log."""
        return (
            f"distilled for {self.steps} steps in {self.seconds:.0f} s: actor KL {self.actor_kl[0]:.4g} -> "
            f"{self.actor_kl[1]:.4g}, critic MSE {self.critic_mse[0]:.4g} -> {self.critic_mse[1]:.4g} "
            f"(first / last steps); {self.statistics} running-statistics tensors copied"
        )


def critic_values(model: BaseAlgorithm, observations: Any, actions: Tensor) -> Tensor:
    """The model's critics at ``(observations, actions)`` as one ``(B, K)`` tensor (SAC's
    ``K = n_critics`` Q values; TQC's ``n_critics * n_quantiles`` quantiles).

    :param model: a SAC or TQC model
    :param observations: a batch of observations (dict of tensors)
    :param actions: ``(B, action_dim)`` actions, scaled to ``[-1, 1]``
    """
    values = model.critic(observations, actions)  # type: ignore[attr-defined]
    if isinstance(values, (tuple, list)):
        values = torch.cat(list(values), dim=1)
    return values.reshape(values.shape[0], -1)


def copy_statistics(teacher: torch.nn.Module, student: torch.nn.Module) -> int:
    """Copy every floating-point buffer (running statistics: the node normalisers' means,
    variances and counts) of ``teacher`` to the buffer of the same name and shape in
    ``student``.

    :return: the number of tensors copied
    """
    theirs = dict(teacher.named_buffers())
    copied = 0
    with torch.no_grad():
        for name, buffer in student.named_buffers():
            source = theirs.get(name)
            if source is not None and source.shape == buffer.shape and source.dtype == buffer.dtype:
                buffer.copy_(source)
                copied += 1
    return copied


def _check_models(teacher: BaseAlgorithm, student: BaseAlgorithm) -> None:
    for role, model in (("teacher", teacher), ("student", student)):
        if not hasattr(model, "critic") or not hasattr(model.policy, "actor"):
            raise ValueError(f"distillation needs SAC or TQC models; the {role} is a {type(model).__name__}")
        if not hasattr(model.actor, "get_action_dist_params"):  # type: ignore[attr-defined]
            raise ValueError(f"the {role}'s actor is not a squashed Gaussian ({type(model).__name__})")
    if teacher.action_space != student.action_space:
        raise ValueError(
            f"the teacher's action space {teacher.action_space} is not the student's {student.action_space}"
        )


def distillation_losses(
    teacher: BaseAlgorithm, student: BaseAlgorithm, observations: Any, stored: Tensor
) -> Tuple[Tensor, Tensor]:
    """The actor and critic terms of the module's loss on one batch.

    :param teacher: the trained model (read only)
    :param student: the model being fitted
    :param observations: a batch of observations
    :param stored: the batch's stored actions ``(B, action_dim)``
    :return: ``(actor_kl, critic_mse)``, scalars with the student's gradients
    :raises ValueError: when the critics' outputs differ in shape (another ``n_critics`` or
        number of quantiles)
    """
    with torch.no_grad():
        mean_t, log_std_t, _ = teacher.actor.get_action_dist_params(observations)  # type: ignore[attr-defined]
        drawn = torch.tanh(mean_t + torch.randn_like(mean_t) * log_std_t.exp())
        uniform = torch.rand_like(stored) * 2 - 1
        source = torch.randint(0, 3, (stored.shape[0], 1), device=stored.device)
        actions = torch.where(source == 0, stored, torch.where(source == 1, drawn, uniform))
        target = critic_values(teacher, observations, actions)
    mean_s, log_std_s, _ = student.actor.get_action_dist_params(observations)  # type: ignore[attr-defined]
    actor_kl = gaussian_kl(mean_t, log_std_t, mean_s, log_std_s).mean()
    values = critic_values(student, observations, actions)
    if values.shape != target.shape:
        raise ValueError(
            f"the student's critics give {values.shape[1]} values per sample, the teacher's {target.shape[1]}: "
            "n_critics (and TQC's n_quantiles) must match"
        )
    critic_mse = ((values - target) ** 2).sum(dim=1).mean()
    return actor_kl, critic_mse


def distill(
    teacher: BaseAlgorithm,
    student: BaseAlgorithm,
    buffer: Optional[ReplayBuffer] = None,
    steps: int = 10_000,
    learning_rate: float = 1e-3,
    batch_size: Optional[int] = None,
    window: int = 100,
    log: Optional[Callable[[str], None]] = None,
    log_every: int = 1000,
) -> DistillationReport:
    """Fit ``student``'s actor and critics to ``teacher``'s on batches of ``buffer`` (see
    the module's docstring), then set its target critics, entropy coefficient and running
    statistics from the result and the teacher.

    :param teacher: a trained SAC or TQC model (not changed)
    :param student: a model of the same algorithm, action space and critic outputs, any
        networks
    :param buffer: the replay buffer to sample states from (default: the student's); a HER
        buffer relabels goals as in training
    :param steps: gradient steps (> 0)
    :param learning_rate: Adam's initial step size, decayed linearly to a tenth
    :param batch_size: samples per step (default: the student's ``batch_size``)
    :param window: steps averaged for the report's first and last losses
    :param log: called with a progress line every ``log_every`` steps (None: silent)
    :param log_every: steps between progress lines
    :return: the report
    :raises ValueError: for models that cannot be distilled into each other, an empty buffer
        or a non-positive ``steps`` / ``learning_rate``
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"distillation steps must be an integer >= 1, got {steps!r}")
    if not (isinstance(learning_rate, (int, float)) and math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"distillation learning rate must be a finite number > 0, got {learning_rate!r}")
    _check_models(teacher, student)
    buffer = buffer if buffer is not None else student.replay_buffer  # type: ignore[attr-defined]
    if buffer is None or buffer.size() == 0:
        raise ValueError("distillation needs a replay buffer with transitions (the states to fit on)")
    batch_size = int(batch_size or student.batch_size)  # type: ignore[attr-defined]
    statistics = copy_statistics(teacher.policy, student.policy)
    modules = [student.actor, student.critic]  # type: ignore[attr-defined]
    parameters: Dict[int, Tensor] = {}
    for module in modules:
        for parameter in module.parameters():
            parameters.setdefault(id(parameter), parameter)
    optimizer = torch.optim.Adam(list(parameters.values()), lr=learning_rate)
    schedule = torch.optim.lr_scheduler.LinearLR(optimizer, start_factor=1.0, end_factor=0.1, total_iters=steps)
    teacher.policy.set_training_mode(False)
    student.policy.set_training_mode(False)  # frozen running statistics; no dropout or batch norm here
    actor_log, critic_log = [], []
    start = time.perf_counter()
    for step in range(1, steps + 1):
        batch = buffer.sample(batch_size, env=None)
        actor_kl, critic_mse = distillation_losses(teacher, student, batch.observations, batch.actions)
        optimizer.zero_grad(set_to_none=True)
        (actor_kl + critic_mse).backward()
        optimizer.step()
        schedule.step()
        actor_log.append(float(actor_kl.detach()))
        critic_log.append(float(critic_mse.detach()))
        if log is not None and (step % log_every == 0 or step == steps):
            recent = slice(-min(window, len(actor_log)), None)
            log(
                f"distillation step {step}/{steps}: actor KL {sum(actor_log[recent]) / len(actor_log[recent]):.4g}, "
                f"critic MSE {sum(critic_log[recent]) / len(critic_log[recent]):.4g}"
            )
    seconds = time.perf_counter() - start
    with torch.no_grad():
        student.critic_target.load_state_dict(student.critic.state_dict())  # type: ignore[attr-defined]
        if getattr(teacher, "log_ent_coef", None) is not None and getattr(student, "log_ent_coef", None) is not None:
            student.log_ent_coef.copy_(teacher.log_ent_coef)  # type: ignore[attr-defined]
            student.ent_coef_optimizer.load_state_dict(teacher.ent_coef_optimizer.state_dict())  # type: ignore
        elif getattr(teacher, "ent_coef_tensor", None) is not None and hasattr(student, "ent_coef_tensor"):
            student.ent_coef_tensor = teacher.ent_coef_tensor.clone().to(student.device)  # type: ignore[attr-defined]
    n = min(window, steps)
    return DistillationReport(
        steps=steps,
        actor_kl=(sum(actor_log[:n]) / n, sum(actor_log[-n:]) / n),
        critic_mse=(sum(critic_log[:n]) / n, sum(critic_log[-n:]) / n),
        statistics=statistics,
        seconds=seconds,
    )


__all__ = ["DistillationReport", "copy_statistics", "critic_values", "distill", "distillation_losses"]
