r"""``GraphSAC``: SB3's SAC with a leaner gradient step, and the ``"GraphPolicy"`` alias.

:meth:`GraphSAC.train` computes what :meth:`stable_baselines3.SAC.train` computes (same
losses, same order of random draws, same optimiser steps, same logged keys
``train/actor_loss``, ``train/critic_loss``, ``train/ent_coef``, ``train/ent_coef_loss``,
``train/n_updates``) and skips work whose result SB3 throws away:

* **The actor loss does not differentiate the critics' parameters.**  SB3's
  ``actor_loss.backward()`` also fills the critics' ``.grad`` (their weight-gradient
  products through every round of the graph network), and the next step's
  ``critic.optimizer.zero_grad()`` discards it.  Here the critics' parameters are marked
  ``requires_grad=False`` while :math:`Q(s, \pi(s))` is recorded, so autograd computes the
  gradient with respect to the action only, which is all the actor needs.
* **The target passes run in** ``torch.inference_mode()`` (the next action of the actor and
  the target critics; SB3 uses ``torch.no_grad()``): no autograd bookkeeping at all.
* **The Polyak update is two fused ops** (``torch._foreach_mul_`` and
  ``torch._foreach_add_``, the same arithmetic as SB3's ``polyak_update``, which runs two ops
  per parameter tensor).

The updated parameters, optimiser states, entropy coefficient and running statistics equal
SB3's step to float tolerance (``tests/models/test_sac.py``).  The critics' ``.grad`` after a
step differ (they hold the critic loss's gradient instead of the unused actor-loss one);
nothing reads them.  ``model.fast_train = False`` runs SB3's own ``SAC.train``.

**Critic warm-up** (``critic_warmup_steps``, default 0: off, SB3's step).  For the first
``critic_warmup_steps`` updates of a model (counted by ``_n_updates``, which a run started
from saved weights resets to 0 and ``--resume`` restores) only the critics learn: the actor
and the entropy coefficient keep their values, so the replay buffer fills with the loaded
policy's behaviour and the critics evaluate it before the actor follows their gradient.  It
is meant for a model moved to a new task (e.g. a one-block policy put among two blocks),
whose critics give the actor a wrong gradient on the new inputs at first.

**Warm-up actions** (``warmup_actions``, default ``"random"``: SB3's uniform random actions
for the first ``learning_starts`` steps).  ``"policy"`` takes the policy's own stochastic
actions in those steps instead, so that a model started from trained weights on an empty
replay buffer (``-i`` without ``--replay-buffer``) fills it with its own behaviour before
any update, e.g. ``-params learning_starts:150000 warmup_actions:policy``: collection
without updates runs several times faster than training.

**Behaviour cloning on demonstrated steps** (``bc_coef``, default 0: off).  With ``bc_coef >
0`` each actor update adds :func:`~sb3_blocks.models.demos.q_filtered_bc_loss` on a batch of
``bc_batch_size`` stored transitions that a training wrapper marked ``info["scripted"]``
(e.g. :class:`~sb3_blocks.envs.wrappers.ScriptedTakeover`'s): the squared distance of the
actor's deterministic action to the demonstrated one, where the critics rate the latter higher
(``bc_q_filter``; Nair et al. 2018).  The replay buffer must store infos
(``HerReplayBuffer(copy_info_dict=True)``); which stored transitions are demonstrations is
read from them (:class:`~sb3_blocks.models.demos.DemoIndex`).  The demonstrated batch is
passed through the networks in evaluation mode, so that it does not enter the input
statistics.  Logged: ``train/bc_loss``, ``train/bc_kept`` (the share the Q-filter kept) and
``train/bc_demos`` (demonstrated transitions in the buffer).

**A teacher** (``teacher``, a model zip's path; default None: off).  With a teacher and
``teacher_coef > 0`` each actor update adds :class:`~sb3_blocks.models.teacher.TeacherTerm`'s
KL from the teacher's Gaussian to the actor's on the batch's states, weighted by
``teacher_coef`` decaying linearly to 0 over ``teacher_steps`` updates (0: constant):
*kickstarting* a student, e.g. one distilled into another architecture, on the states it
reaches itself.  The model saves the path; the teacher's policy is loaded when first needed.
``teacher_warmup_steps`` (default 0) makes the first updates pure imitation: below it the
actor learns the teacher term alone (SAC's actor loss, whose gradient comes from critics
that have not yet seen the student's data, is left out) and the entropy coefficient keeps
its value, while the critics learn as usual on the data of a policy close to the teacher.
``teacher_divergence="reverse"`` takes the KL from the actor's Gaussian to the teacher's
instead, which holds a student wider than the teacher to the teacher's means more firmly.
``teacher="script"`` (or ``"script:funnel"``, its teaching version) makes the pick-and-place script the teacher
(:class:`~sb3_blocks.models.teacher.ScriptTeacherTerm`): a narrow Gaussian around the
script's action on each of the batch's states.
Logged: ``train/teacher_kl`` (the unweighted KL, in the direction used) and
``train/teacher_coef``.

Usage::

    from sb3_blocks.models import GraphSAC

    model = GraphSAC("GraphPolicy", env, replay_buffer_class=HerReplayBuffer)
    # any SAC policy works, e.g. SB3's MLP: GraphSAC("MultiInputPolicy", env, ...)

The short name lives only in :attr:`GraphSAC.policy_aliases`
(``{**SAC.policy_aliases, "GraphPolicy": GraphSACPolicy}``); ``SAC.policy_aliases`` is
not modified.  Models saved by ``GraphSAC`` load with ``SAC.load`` and the other way round.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, ClassVar, Dict, Iterator, List, Optional, Sequence, Tuple, Type

import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from torch import Tensor

from sb3_blocks.models.demos import DemoIndex, q_filtered_bc_loss
from sb3_blocks.models.executed import ExecutedActionMixin
from sb3_blocks.models.policies import GraphSACPolicy
from sb3_blocks.models.teacher import GaussianTeacherTerm, teacher_term


def checked_warmup_steps(value: Any) -> int:
    """``critic_warmup_steps`` as an int (GraphSAC's and GraphTQC's argument).

    :param value: the argument
    :raises ValueError: if it is not an integer >= 0
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"critic_warmup_steps must be an integer >= 0, got {value!r}")
    if value < 0:
        raise ValueError(f"critic_warmup_steps must be >= 0 (0 turns the warm-up off), got {value}")
    return int(value)


def checked_teacher_warmup(value: Any, teacher: Optional[str], teacher_steps: int) -> int:
    """``teacher_warmup_steps`` as an int (GraphSAC's argument).

    :param value: the argument
    :param teacher: the teacher's path (None: no teacher)
    :param teacher_steps: updates over which the teacher's weight decays to 0 (0: constant)
    :raises ValueError: if it is not an integer >= 0, is > 0 without a teacher, or is not
        below a ``teacher_steps`` > 0 (the teacher's weight would reach 0 in the warm-up)
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"teacher_warmup_steps must be an integer >= 0 (0 turns it off), got {value!r}")
    if value > 0 and teacher is None:
        raise ValueError(
            f"teacher_warmup_steps={value} needs a teacher: set teacher to a model zip or the warm-up to 0"
        )
    if value > 0 and 0 < teacher_steps <= value:
        raise ValueError(
            f"teacher_warmup_steps={value} must be below teacher_steps={teacher_steps}, "
            "over which the teacher's weight decays to 0"
        )
    return int(value)


#: Values of ``warmup_actions``: what acts before ``learning_starts``.
WARMUP_ACTIONS = ("random", "policy")


@contextmanager
def frozen(parameters: Sequence[Tensor]) -> Iterator[None]:
    """Mark ``parameters`` as not requiring gradients inside the block (operations recorded
    there do not differentiate them), and restore each one's flag afterwards."""
    flags = [p.requires_grad for p in parameters]
    for p in parameters:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(parameters, flags):
            p.requires_grad_(flag)


@torch.no_grad()
def foreach_polyak_update(params: Sequence[Tensor], target_params: Sequence[Tensor], tau: float) -> None:
    r""":math:`\theta' \leftarrow (1 - \tau)\,\theta' + \tau\,\theta` for every pair, as SB3's
    ``polyak_update`` (same two operations, same order), in two multi-tensor calls.

    :param params: source tensors (parameters or buffers)
    :param target_params: destination tensors, same shapes, updated in place
    :param tau: the soft-update coefficient (1: copy)
    :raises ValueError: if the two lists differ in length
    """
    if len(params) != len(target_params):
        raise ValueError(f"polyak update of {len(params)} tensors into {len(target_params)} targets")
    if not params:
        return
    targets = [t.data for t in target_params]
    torch._foreach_mul_(targets, 1 - tau)
    torch._foreach_add_(targets, [p.data for p in params], alpha=tau)


class GraphSAC(ExecutedActionMixin, SAC):
    """SB3's SAC with the leaner gradient step described in the module docstring, and the
    short policy name ``"GraphPolicy"`` for :class:`~sb3_blocks.models.GraphSACPolicy`.

    Takes the arguments of :class:`stable_baselines3.SAC`, and two more.  It stores the action
    an env reports as executed (``info["executed_action"]``, e.g. from
    :class:`~sb3_blocks.envs.wrappers.ScriptedTakeover`;
    :class:`~sb3_blocks.models.executed.ExecutedActionMixin`) in place of the proposed one.
    ``GraphSAC("GraphPolicy", env, ...)`` builds the same model as
    ``SAC(GraphSACPolicy, env, ...)``.

    :param args: positional arguments of :class:`stable_baselines3.SAC`
    :param critic_warmup_steps: number of first updates (``_n_updates`` below it) in which
        only the critics are trained (see the module docstring); 0 (the default) is SB3's SAC
    :param warmup_actions: what acts in the first ``learning_starts`` steps: ``"random"`` (the
        default, SB3's uniform random actions) or ``"policy"`` (the policy's stochastic
        actions; see the module docstring)
    :param bc_coef: weight of the behaviour-cloning term on demonstrated steps (see the
        module docstring); 0 (the default) is SB3's SAC
    :param bc_batch_size: demonstrated transitions per actor update when ``bc_coef > 0``
    :param bc_q_filter: clone a demonstrated action only where the critics rate it above the
        actor's own (True, the default); False clones every one
    :param teacher: a trained model's zip whose policy the actor is pulled toward (see the
        module docstring), or ``"script"`` for the pick-and-place script (``"script:funnel"``
        for its teaching version); None (the default): no teacher
    :param teacher_coef: the teacher term's initial weight (> 0 with a teacher)
    :param teacher_steps: updates over which that weight decays linearly to 0 (0: constant)
    :param teacher_warmup_steps: number of first updates in which the actor learns the
        teacher term alone (see the module docstring); 0 (the default): SAC's loss throughout
    :param teacher_divergence: ``"forward"`` (the default), the KL from the teacher's Gaussian
        to the actor's, or ``"reverse"``, from the actor's to the teacher's
        (:class:`~sb3_blocks.models.teacher.TeacherTerm`)
    :param kwargs: keyword arguments of :class:`stable_baselines3.SAC`
    :raises ValueError: if ``critic_warmup_steps`` is negative or not an integer,
        ``warmup_actions`` is neither ``"random"`` nor ``"policy"``, ``bc_coef`` is negative
        or ``bc_batch_size`` is not a positive integer, or for a teacher's weight that is not
        a number > 0, a negative ``teacher_steps`` or an unknown ``teacher_divergence``, or a
        ``teacher_warmup_steps`` that is negative, set without a teacher, or not below a
        ``teacher_steps`` > 0
    :cvar fast_train: use the leaner :meth:`train` (``True``); set ``model.fast_train = False``
        to run SB3's ``SAC.train`` unchanged (it is saved with the model then)
    """

    policy_aliases: ClassVar[Dict[str, Type[BasePolicy]]] = {  # type: ignore[misc]
        **SAC.policy_aliases,
        "GraphPolicy": GraphSACPolicy,
    }
    fast_train: bool = True

    def __init__(
        self,
        *args: Any,
        critic_warmup_steps: int = 0,
        warmup_actions: str = "random",
        bc_coef: float = 0.0,
        bc_batch_size: int = 128,
        bc_q_filter: bool = True,
        teacher: Optional[str] = None,
        teacher_coef: float = 1.0,
        teacher_steps: int = 0,
        teacher_warmup_steps: int = 0,
        teacher_divergence: str = "forward",
        **kwargs: Any,
    ) -> None:
        if warmup_actions not in WARMUP_ACTIONS:
            raise ValueError(f"warmup_actions must be one of {', '.join(WARMUP_ACTIONS)}, got {warmup_actions!r}")
        if isinstance(bc_coef, bool) or not isinstance(bc_coef, (int, float)) or not bc_coef >= 0:
            raise ValueError(f"bc_coef must be a number >= 0 (0 turns behaviour cloning off), got {bc_coef!r}")
        if isinstance(bc_batch_size, bool) or not isinstance(bc_batch_size, (int, np.integer)) or bc_batch_size < 1:
            raise ValueError(f"bc_batch_size must be a positive integer, got {bc_batch_size!r}")
        self.critic_warmup_steps = checked_warmup_steps(critic_warmup_steps)
        self.warmup_actions = str(warmup_actions)
        self.bc_coef = float(bc_coef)
        self.bc_batch_size = int(bc_batch_size)
        self.bc_q_filter = bool(bc_q_filter)
        self.demo_index = DemoIndex()
        self.teacher = None if teacher is None else str(teacher)
        self.teacher_coef = teacher_coef
        self.teacher_steps = teacher_steps
        self.teacher_divergence = teacher_divergence
        self.teacher_term: Optional[GaussianTeacherTerm] = None
        self._teacher_term()  # checks the settings
        self.teacher_warmup_steps = checked_teacher_warmup(teacher_warmup_steps, self.teacher, teacher_steps)
        super().__init__(*args, **kwargs)

    def _excluded_save_params(self) -> List[str]:
        """SB3's, the demonstration index (rebuilt from the buffer's infos) and the loaded
        teacher (the model keeps its path)."""
        return [*super()._excluded_save_params(), "demo_index", "teacher_term"]

    def _teacher_term(self) -> Optional[GaussianTeacherTerm]:
        """The teacher term of the current settings (built again when they changed, e.g. after
        ``load``, which restores the settings but not the loaded teacher); None without one."""
        teacher = getattr(self, "teacher", None)
        if teacher is None:
            self.teacher_term = None
            return None
        term = getattr(self, "teacher_term", None)
        divergence = getattr(self, "teacher_divergence", "forward")  # absent from models saved before it
        settings = (str(teacher), self.teacher_coef, self.teacher_steps, divergence)
        if term is None or (term.path, term.coef, term.steps, term.divergence) != settings:
            term = teacher_term(*settings)
            self.teacher_term = term
        return term

    def _store_transition(self, replay_buffer: ReplayBuffer, *args: Any) -> None:
        """Store the step as SB3 does (the executed action where an info reports one), and
        mark its demonstrated transitions when behaviour cloning is on (``args``: SB3's
        ``buffer_action, new_obs, reward, dones, infos``)."""
        position = replay_buffer.pos
        super()._store_transition(replay_buffer, *args)
        if self.bc_coef > 0:
            self.demo_index.record(replay_buffer, position, args[-1])

    def _sample_action(
        self, learning_starts: int, action_noise: Optional[ActionNoise] = None, n_envs: int = 1
    ) -> Tuple[np.ndarray, np.ndarray]:
        """SB3's exploration action; with ``warmup_actions="policy"`` the policy's own
        stochastic action also before ``learning_starts`` (SB3 samples uniformly there)."""
        if self.warmup_actions == "policy":  # set by __init__, which SB3's load runs too
            learning_starts = 0
        return super()._sample_action(learning_starts, action_noise, n_envs)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """``gradient_steps`` SAC updates on batches of ``batch_size`` replayed transitions:
        SB3's ``SAC.train``, computed as the module docstring says.

        :param gradient_steps: number of updates
        :param batch_size: transitions per update
        """
        warmup = self.critic_warmup_steps  # set by __init__, which SB3's load runs too
        teacher_warmup = getattr(self, "teacher_warmup_steps", 0)  # absent from models saved before it
        if not self.fast_train:
            if self._n_updates < warmup:
                raise ValueError(
                    f"critic_warmup_steps={warmup} needs GraphSAC's own step: set model.fast_train = True"
                    " (SB3's SAC.train always updates the actor)"
                )
            if self.bc_coef > 0:
                raise ValueError(
                    f"bc_coef={self.bc_coef} needs GraphSAC's own step: set model.fast_train = True or bc_coef = 0"
                )
            if getattr(self, "teacher", None) is not None:
                raise ValueError("a teacher needs GraphSAC's own step: set model.fast_train = True or teacher = None")
            super().train(gradient_steps, batch_size)
            return
        assert self.replay_buffer is not None, "train() needs a replay buffer (call learn() or _setup_model())"
        if self.bc_coef > 0:
            self.demo_index.sync(self.replay_buffer)
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        critic_params = list(self.critic.parameters())
        target_params = list(self.critic_target.parameters())
        ent_coef_losses, ent_coefs = [], []
        actor_losses, critic_losses = [], []
        bc_losses: List[float] = []
        bc_kept: List[float] = []
        teacher = self._teacher_term()
        teacher_kls: List[float] = []

        for gradient_step in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()
            learn_actor = self._n_updates + gradient_step >= warmup
            imitate = teacher is not None and self._n_updates + gradient_step < teacher_warmup

            teacher_loss = None
            if learn_actor:
                # SB3's Actor.action_log_prob, in its two parts: the Gaussian is the teacher term's
                mean, log_std, dist_kwargs = self.actor.get_action_dist_params(replay_data.observations)
                actions_pi, log_prob = self.actor.action_dist.log_prob_from_params(mean, log_std, **dist_kwargs)
                log_prob = log_prob.reshape(-1, 1)
                if teacher is not None:
                    teacher_loss = teacher.loss(
                        replay_data.observations, mean, log_std, self._n_updates + gradient_step
                    )
                    if teacher_loss is not None:
                        teacher_kls.append(teacher_loss.item() / teacher.coef_at(self._n_updates + gradient_step))

            ent_coef_loss = None
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = torch.exp(self.log_ent_coef.detach())
                if learn_actor and not imitate:  # in the warm-ups the coefficient keeps its value
                    assert isinstance(self.target_entropy, float)
                    ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                    ent_coef_losses.append(ent_coef_loss.item())
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())
            if ent_coef_loss is not None and self.ent_coef_optimizer is not None:
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()

            with torch.inference_mode():
                next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
                next_q_values = torch.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
                next_q_values, _ = torch.min(next_q_values, dim=1, keepdim=True)
                next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
            target_q_values = target_q_values.clone()  # a normal tensor: autograd may save it

            current_q_values = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            assert isinstance(critic_loss, Tensor)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if learn_actor and imitate:
                assert teacher_loss is not None, "the teacher's weight is > 0 in its warm-up (checked by __init__)"
                self.actor.optimizer.zero_grad()
                teacher_loss.backward()
                self.actor.optimizer.step()
            elif learn_actor:
                bc_loss = self._bc_term(bc_kept) if self.bc_coef > 0 else None
                extra = [term for term in (bc_loss, teacher_loss) if term is not None]
                actor_losses.append(
                    self._actor_step(
                        replay_data.observations,
                        actions_pi,
                        log_prob,
                        ent_coef,
                        critic_params,
                        sum(extra[1:], extra[0]) if extra else None,
                    )
                )
                if bc_loss is not None:
                    bc_losses.append(bc_loss.item())

            if gradient_step % self.target_update_interval == 0:
                foreach_polyak_update(critic_params, target_params, self.tau)
                foreach_polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        if actor_losses:  # none in the warm-ups
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if len(ent_coef_losses) > 0:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
        if teacher is not None:
            self.logger.record("train/teacher_coef", teacher.coef_at(self._n_updates))
            if teacher_kls:
                self.logger.record("train/teacher_kl", np.mean(teacher_kls))
        if self.bc_coef > 0:
            self.logger.record("train/bc_demos", self.demo_index.count)
            if bc_losses:
                self.logger.record("train/bc_loss", np.mean(bc_losses))
                self.logger.record("train/bc_kept", np.mean(bc_kept))

    def _bc_term(self, kept: List[float]) -> Optional[Tensor]:
        """The behaviour-cloning loss on one batch of demonstrated transitions (None when the
        buffer holds none yet), computed in evaluation mode; appends the kept share to
        ``kept``."""
        demos = self.demo_index.sample(self.bc_batch_size, env=self._vec_normalize_env)
        if demos is None:
            return None
        self.policy.set_training_mode(False)
        try:
            term = q_filtered_bc_loss(self.actor, self.critic, demos, self.bc_coef, self.bc_q_filter)
        finally:
            self.policy.set_training_mode(True)
        kept.append(term.kept)
        return term.loss

    def _actor_step(
        self,
        observations: Any,
        actions_pi: Tensor,
        log_prob: Tensor,
        ent_coef: Tensor,
        critic_params: Sequence[Tensor],
        bc_loss: Optional[Tensor] = None,
    ) -> float:
        r"""One actor update, :math:`\alpha \log\pi(a|s) - \min_j Q_j(s, a)` with
        :math:`a \sim \pi(s)`, differentiated with respect to the action only (the critics
        are frozen while it is recorded), plus ``bc_loss`` (the behaviour-cloning and teacher
        terms) where given; returns the SAC part of the loss (SB3's ``train/actor_loss``)."""
        with frozen(critic_params):
            q_values_pi = torch.cat(self.critic(observations, actions_pi), dim=1)
        min_qf_pi, _ = torch.min(q_values_pi, dim=1, keepdim=True)
        actor_loss = (ent_coef * log_prob - min_qf_pi).mean()
        logged = actor_loss.item()
        if bc_loss is not None:
            actor_loss = actor_loss + bc_loss
        self.actor.optimizer.zero_grad()
        actor_loss.backward()
        self.actor.optimizer.step()
        return logged


__all__ = ["GraphSAC", "checked_teacher_warmup", "checked_warmup_steps", "foreach_polyak_update", "frozen"]
