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

**The pick-and-place script as a teacher** (``teacher="script"``,
:class:`ScriptTeacherTerm`): the script of :mod:`sb3_blocks.envs.scripted` keeps no memory
between steps, so it can label any stored state, HER's relabelled goals included, with the
action it would take there (noiseless, clipped to :math:`[-1, 1]`): imitation on the student's
own states (DAgger, Ross et al. 2011).  The script is taken as a teacher whose Gaussian, before
the squashing, is centred on that action and has a fixed spread :math:`\sigma`
(:data:`SCRIPT_STD`), so the term is the same forward KL, and it trains the student's spread as
well as its mean (a fresh student's spread, ~1, would otherwise stay: its rollouts would be
noise):

.. math::

    \mu_{\text{script}}(s) = \operatorname{artanh} \operatorname{clip}\big(a_{\text{script}}(s),
        -c, c\big), \qquad
    L_{\text{script}} = \lambda_t \, \frac{1}{B} \sum_b
        \mathrm{KL}\big(\mathcal N(\mu_{\text{script}}(s_b), \sigma) \,\|\,
        \mathcal N(\mu_S(s_b), \sigma_S(s_b))\big)

with :math:`c` :data:`SCRIPT_CLIP` (the script's full-scale actions, :math:`\pm 1`, would
have no finite mean).  It reads the Dictstate layout the script reads (``observation``,
``desired_goal``, ``block_mask``); the labels are computed on the CPU, one state at a time
(~30 us each here).  ``teacher="script:funnel"`` teaches the script's teaching version
(``PickAndPlaceScript(funnel=True)``), whose motion is continuous in the state up to the grasp
and the release.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np
import torch
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from torch import Tensor

from sb3_blocks.envs.scripted import PickAndPlaceScript

DIVERGENCES = ("forward", "reverse")
#: The ``teacher`` value that selects the pick-and-place script instead of a model zip.
SCRIPT_TEACHER = "script"
#: The ``teacher`` value that selects the script's teaching version, which moves in a funnel
#: (:class:`~sb3_blocks.envs.scripted.PickAndPlaceScript` with ``funnel=True``).
FUNNEL_SCRIPT_TEACHER = "script:funnel"
#: The script's keyword arguments for each of those ``teacher`` values.
SCRIPT_TEACHERS: Dict[str, Dict[str, Any]] = {SCRIPT_TEACHER: {}, FUNNEL_SCRIPT_TEACHER: {"funnel": True}}
#: The spread (before the squashing) of the Gaussian the script teaches: its noise in
#: ``ScriptedTakeover`` is 0.1 too, at which it still builds 3-block towers in 0.80 of 50.
SCRIPT_STD = 0.1
#: The script's actions are clipped to this before ``artanh`` (``tanh(2.09)``).
SCRIPT_CLIP = 0.97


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


class GaussianTeacherTerm:
    """What both teacher terms share: the weight :math:`\\lambda` decaying over ``steps``
    updates and the KL in the direction of ``divergence`` between the teacher's Gaussian,
    which a subclass gives in :meth:`gaussian`, and the student's.

    :param coef: the initial weight :math:`\\lambda` (> 0)
    :param steps: updates over which the weight decays linearly to 0 (0: constant)
    :param divergence: ``"forward"`` (the default), KL from the teacher to the student, or
        ``"reverse"``, KL from the student to the teacher (see the module docstring)
    :raises ValueError: for a weight that is not a finite number > 0, a negative ``steps`` or
        another ``divergence``
    """

    path: str

    def __init__(self, coef: float, steps: int = 0, divergence: str = "forward") -> None:
        if isinstance(coef, bool) or not isinstance(coef, (int, float)) or not (math.isfinite(coef) and coef > 0):
            raise ValueError(f"teacher_coef must be a finite number > 0 with a teacher, got {coef!r}")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"teacher_steps must be an integer >= 0 (0: a constant weight), got {steps!r}")
        if divergence not in DIVERGENCES:
            raise ValueError(f"teacher_divergence must be one of {', '.join(DIVERGENCES)}, got {divergence!r}")
        self.coef, self.steps, self.divergence = float(coef), int(steps), divergence

    def coef_at(self, n_updates: int) -> float:
        """The weight after ``n_updates`` updates."""
        if self.steps == 0:
            return self.coef
        return self.coef * max(0.0, 1.0 - n_updates / self.steps)

    def gaussian(self, observations: Any, mean: Tensor) -> Tuple[Tensor, Tensor]:
        """The teacher's Gaussian ``(mean, log_std)`` on ``observations``, each of the shape of
        the student's ``mean``."""
        raise NotImplementedError

    def loss(self, observations: Any, mean: Tensor, log_std: Tensor, n_updates: int) -> Optional[Tensor]:
        """:math:`\\lambda_t` times the mean KL between the teacher's and the student's Gaussian
        ``(mean, log_std)`` on ``observations`` (in the direction of ``divergence``); None once
        the weight is 0."""
        coef = self.coef_at(n_updates)
        if coef <= 0:
            return None
        mean_t, log_std_t = self.gaussian(observations, mean)
        if self.divergence == "reverse":
            return coef * gaussian_kl(mean, log_std, mean_t, log_std_t).mean()
        return coef * gaussian_kl(mean_t, log_std_t, mean, log_std).mean()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.path!r}, coef={self.coef}, steps={self.steps}, "
            f"divergence={self.divergence!r})"
        )


class TeacherTerm(GaussianTeacherTerm):
    """The kickstarting term of the module's docstring for one teacher model.

    :param path: the teacher's model zip (a squashed-Gaussian policy: SAC, TQC)
    :param coef: the initial weight :math:`\\lambda` (> 0)
    :param steps: updates over which the weight decays linearly to 0 (0: constant)
    :param divergence: ``"forward"`` (the default), KL from the teacher to the student, or
        ``"reverse"``, KL from the student to the teacher (see the module docstring)
    :raises ValueError: as :class:`GaussianTeacherTerm`
    """

    def __init__(self, path: Union[str, Path], coef: float, steps: int = 0, divergence: str = "forward") -> None:
        super().__init__(coef, steps, divergence)
        self.path = str(path)
        self._policy: Optional[BasePolicy] = None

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

    def gaussian(self, observations: Any, mean: Tensor) -> Tuple[Tensor, Tensor]:
        """The teacher actor's Gaussian on ``observations`` (no gradient).

        :raises ValueError: when the teacher's actions have another size than the student's
        """
        with torch.no_grad():
            mean_t, log_std_t, _ = self.policy(mean.device).actor.get_action_dist_params(observations)  # type: ignore
        if mean_t.shape != mean.shape:
            raise ValueError(
                f"teacher {self.path} gives actions of shape {tuple(mean_t.shape[1:])}, "
                f"the student {tuple(mean.shape[1:])}"
            )
        return mean_t, log_std_t


def script_actions(script: Any, observations: Dict[str, Tensor]) -> Tensor:
    """The noiseless actions ``(B, 4)`` of ``script`` (a
    :class:`~sb3_blocks.envs.scripted.PickAndPlaceScript`) on a batch of Dict observations
    ``{key: (B, ...)}``, clipped to ``[-1, 1]``, on the observations' device."""
    arrays = {key: value.detach().cpu().numpy() for key, value in observations.items()}
    first = next(iter(observations.values()))
    actions = np.empty((first.shape[0], 4), dtype=np.float32)
    for b in range(first.shape[0]):
        motion, fingers = script.plan({key: array[b] for key, array in arrays.items()})
        actions[b, :3], actions[b, 3] = motion, fingers
    return torch.as_tensor(np.clip(actions, -1.0, 1.0), device=first.device)


class ScriptTeacherTerm(GaussianTeacherTerm):
    """The script's term of the module's docstring (``teacher="script"``, or
    ``"script:funnel"`` for the script's teaching version).

    :param coef: the initial weight :math:`\\lambda` (> 0)
    :param steps: updates over which the weight decays linearly to 0 (0: constant)
    :param divergence: ``"forward"`` (the default), the KL from the script's Gaussian to the
        student's, or ``"reverse"``, from the student's to the script's
    :param name: which script, a key of :data:`SCRIPT_TEACHERS`
    :raises ValueError: as :class:`GaussianTeacherTerm`, or for an unknown ``name``
    """

    def __init__(self, coef: float, steps: int = 0, divergence: str = "forward", name: str = SCRIPT_TEACHER) -> None:
        super().__init__(coef, steps, divergence)
        if name not in SCRIPT_TEACHERS:
            raise ValueError(f"unknown script teacher {name!r}: use one of {sorted(SCRIPT_TEACHERS)}")
        self.path = name
        self.script = PickAndPlaceScript(**SCRIPT_TEACHERS[name])

    def gaussian(self, observations: Any, mean: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """The script's Gaussian ``(mean, log_std)``, each ``(B, 4)``, on ``observations``.

        :raises ValueError: when the student's actions (``mean``, if given) are not the
            script's 4 (motion, fingers)
        """
        if mean is not None and mean.shape[-1] != 4:
            raise ValueError(
                f"the script teaches 4-dimensional Fetch actions, the student's are {tuple(mean.shape[1:])}"
            )
        actions = script_actions(self.script, observations)
        mean_t = torch.atanh(actions.clamp(-SCRIPT_CLIP, SCRIPT_CLIP))
        return mean_t, torch.full_like(mean_t, math.log(SCRIPT_STD))


def teacher_term(
    teacher: Union[str, Path], coef: float, steps: int = 0, divergence: str = "forward"
) -> GaussianTeacherTerm:
    """The term for GraphSAC's ``teacher``: :class:`ScriptTeacherTerm` for a key of
    :data:`SCRIPT_TEACHERS` (``"script"``, ``"script:funnel"``; another ``"script:..."`` is an
    error), else :class:`TeacherTerm` of that model zip (arguments as theirs)."""
    if str(teacher) in SCRIPT_TEACHERS or str(teacher).startswith(SCRIPT_TEACHER + ":"):
        return ScriptTeacherTerm(coef, steps, divergence, str(teacher))
    return TeacherTerm(teacher, coef, steps, divergence)


__all__ = [
    "DIVERGENCES",
    "FUNNEL_SCRIPT_TEACHER",
    "GaussianTeacherTerm",
    "SCRIPT_CLIP",
    "SCRIPT_STD",
    "SCRIPT_TEACHER",
    "SCRIPT_TEACHERS",
    "ScriptTeacherTerm",
    "TeacherTerm",
    "gaussian_kl",
    "load_policy",
    "script_actions",
    "teacher_term",
]
