r"""A trained policy as a teacher: a term of the actor's loss toward it (*kickstarting*).

A student network of another architecture, started from a distillation of a trained model
(:mod:`sb3_blocks.training.distillation`) or from scratch, acts worse than the model on the
states *it* reaches, which the distillation's replay buffer (of the model's own behaviour)
does not hold.  Kickstarting (Schmitt et al. 2018, "Kickstarting deep reinforcement
learning") adds to the student's RL loss the divergence from the teacher on the states of
the student's own batches, with a weight that decays to 0, so the student follows the
teacher where its own data goes and the RL loss takes over:

.. math::

    L_{\text{actor}} = L_{\text{SAC}} + \lambda_t \, \frac{1}{B} \sum_b
        \mathrm{KL}\big(\mathcal N(\mu_T(s_b), \sigma_T(s_b)) \,\|\,
        \mathcal N(\mu_S(s_b), \sigma_S(s_b))\big),
    \qquad \lambda_t = \lambda \max(0, 1 - t / T)

with the Gaussians those of the actors before the ``tanh`` squashing, :math:`t` the model's
update count and :math:`T` ``steps`` (0: :math:`\lambda` throughout).  That *forward* KL
lets a student wider than the teacher off lightly: its mean error is divided by the
student's variance.  ``divergence="reverse"`` takes
:math:`\mathrm{KL}(\mathcal N_S \| \mathcal N_T)` instead, whose mean error is divided by
the teacher's variance and which penalises a student wider than the teacher (SAC's own
policy step is a reverse KL, to the critics' Boltzmann policy).

:class:`TeacherTerm` holds the teacher's path, weight and horizon and loads the teacher's
policy (its networks only, frozen, in evaluation mode) when first needed; a model saves the
path, not the teacher.  :class:`~sb3_blocks.models.GraphSAC` takes it as ``teacher``,
``teacher_coef`` and ``teacher_steps``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Optional, Union

import torch
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from torch import Tensor

DIVERGENCES = ("forward", "reverse")


def gaussian_kl(mean_p: Tensor, log_std_p: Tensor, mean_q: Tensor, log_std_q: Tensor) -> Tensor:
    r""":math:`\mathrm{KL}(p \| q)` of diagonal Gaussians, summed over the last dimension.

    Shapes: every input ``(B, D)``; output ``(B,)``.
    """
    var_p, var_q = torch.exp(2 * log_std_p), torch.exp(2 * log_std_q)
    return (log_std_q - log_std_p + (var_p + (mean_p - mean_q) ** 2) / (2 * var_q) - 0.5).sum(dim=-1)


def load_policy(path: Union[str, Path], device: Union[str, torch.device] = "cpu") -> BasePolicy:
    """The policy (actor and critics) of the model zip at ``path``, in evaluation mode with
    its parameters frozen; the algorithm, optimizers and replay buffer are not built.

    Security: a model zip is a pickle, and loading it runs the code it holds.

    :param path: a model zip saved by SB3 (SAC, TQC, ...)
    :param device: torch device to load onto
    :raises ValueError: when the zip holds no policy weights
    """
    data, params, _ = load_from_zip_file(path, device=device, print_system_info=False)
    if not data or not params or "policy" not in params:
        raise ValueError(f"{path} holds no policy weights")
    policy = data["policy_class"](
        data["observation_space"], data["action_space"], lambda _: 0.0, **(data.get("policy_kwargs") or {})
    )
    policy.load_state_dict(params["policy"])
    policy.to(device)
    policy.set_training_mode(False)
    for parameter in policy.parameters():
        parameter.requires_grad_(False)
    return policy


class TeacherTerm:
    """The kickstarting term of the module's docstring for one teacher.

    :param path: the teacher's model zip (a squashed-Gaussian policy: SAC, TQC)
    :param coef: the initial weight :math:`\\lambda` (> 0)
    :param steps: updates over which the weight decays linearly to 0 (0: constant)
    :param divergence: ``"forward"`` (the default), KL from the teacher to the student, or
        ``"reverse"``, KL from the student to the teacher (see the module docstring)
    :raises ValueError: for a weight that is not a finite number > 0, a negative ``steps`` or
        another ``divergence``
    """

    def __init__(self, path: Union[str, Path], coef: float, steps: int = 0, divergence: str = "forward") -> None:
        if isinstance(coef, bool) or not isinstance(coef, (int, float)) or not (math.isfinite(coef) and coef > 0):
            raise ValueError(f"teacher_coef must be a finite number > 0 with a teacher, got {coef!r}")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"teacher_steps must be an integer >= 0 (0: a constant weight), got {steps!r}")
        if divergence not in DIVERGENCES:
            raise ValueError(f"teacher_divergence must be one of {', '.join(DIVERGENCES)}, got {divergence!r}")
        self.path, self.coef, self.steps, self.divergence = str(path), float(coef), int(steps), divergence
        self._policy: Optional[BasePolicy] = None

    def coef_at(self, n_updates: int) -> float:
        """The weight after ``n_updates`` updates."""
        if self.steps == 0:
            return self.coef
        return self.coef * max(0.0, 1.0 - n_updates / self.steps)

    def policy(self, device: Union[str, torch.device]) -> BasePolicy:
        """The teacher's policy, loaded on first use.

        :raises ValueError: when the teacher's actor is not a squashed Gaussian
        """
        if self._policy is None:
            policy = load_policy(self.path, device)
            if not hasattr(getattr(policy, "actor", None), "get_action_dist_params"):
                raise ValueError(f"teacher {self.path} has no squashed-Gaussian actor ({type(policy).__name__})")
            self._policy = policy
        return self._policy

    def loss(self, observations: Any, mean: Tensor, log_std: Tensor, n_updates: int) -> Optional[Tensor]:
        """:math:`\\lambda_t` times the mean KL between the teacher's and the student's Gaussian
        ``(mean, log_std)`` on ``observations`` (in the direction of ``divergence``); None once
        the weight is 0.

        :raises ValueError: when the teacher's actions have another size than the student's
        """
        coef = self.coef_at(n_updates)
        if coef <= 0:
            return None
        with torch.no_grad():
            mean_t, log_std_t, _ = self.policy(mean.device).actor.get_action_dist_params(observations)  # type: ignore
        if mean_t.shape != mean.shape:
            raise ValueError(
                f"teacher {self.path} gives actions of shape {tuple(mean_t.shape[1:])}, "
                f"the student {tuple(mean.shape[1:])}"
            )
        if self.divergence == "reverse":
            return coef * gaussian_kl(mean, log_std, mean_t, log_std_t).mean()
        return coef * gaussian_kl(mean_t, log_std_t, mean, log_std).mean()

    def __repr__(self) -> str:
        return f"TeacherTerm({self.path!r}, coef={self.coef}, steps={self.steps}, divergence={self.divergence!r})"


__all__ = ["DIVERGENCES", "TeacherTerm", "gaussian_kl", "load_policy"]
