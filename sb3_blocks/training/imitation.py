r"""Clone the pick-and-place script into a policy: behaviour cloning on noise-injected rollouts.

The script of :mod:`sb3_blocks.envs.scripted` builds 3-block towers in ~0.96 of fresh starts;
a network taught it online, on its own few states (``teacher: script``, DAgger), learns the
layouts it has seen and nothing else (BENCHMARKS.md, forty-ninth session).  Here the states
come from the script instead, in many episodes: each episode :math:`e` is driven by the
script with motion noise of a spread :math:`\sigma_e` drawn uniformly in
``[0, noise]`` (so that the data hold the states off the script's path and the way back to
it: DART, Laskey et al. 2017), and every visited state :math:`s` is labelled with the
noiseless script's action.  The actor then fits the labels by the teacher term of
:mod:`sb3_blocks.models.teacher` (the KL from a narrow Gaussian around each label to the
actor's Gaussian, which sets the actor's spread too):

.. math::

    L = \frac{1}{B} \sum_b \mathrm{KL}\big(\mathcal N(\operatorname{artanh}
        \operatorname{clip}(a_{\text{script}}(s_b), -c, c), \sigma) \,\|\,
        \mathcal N(\mu(s_b), \sigma(s_b))\big)

on batches of ``batch_size`` states drawn uniformly, with the actor's own optimizer, its
learning rate optionally following an SB3 schedule over the whole fit (e.g. a linear decay:
at a constant rate, 50-episode checks of the same fit swung by up to 0.5 between checks), and
optionally with an exponential moving average of the actor's weights kept beside it
(:func:`actor_average`, torch's ``AveragedModel``; :func:`use_average` copies it into the
actor, which is what ``imitate --ema`` saves).  The critics and the entropy coefficient are
left as they are: a run started from the result (``python -m sb3_blocks.train -i``) trains
them, and the actor can be held near the script by ``teacher: script:funnel`` meanwhile.

:func:`collect_script_states` gathers the states, :func:`script_labels` labels them,
:func:`clone_script` fits an actor; ``python -m sb3_blocks.imitate`` does the three for a new
model (:mod:`sb3_blocks.imitate`).  DAgger's rounds (Ross et al. 2011) follow with
:func:`collect_policy_states`: the fitted actor's own episodes, labelled by the script and
added to the states, and the actor fitted on all of them again (``--dagger-rounds``): the
states where the learner goes wrong, which the script's own episodes seldom visit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.save_util import save_to_pkl
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import update_learning_rate
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her import HerReplayBuffer
from torch import Tensor
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from sb3_blocks.envs.layout import BLOCK_OBS_DIM, BLOCK_VELOCITIES, ROBOT_OBS_DIM, ROBOT_VELOCITIES
from sb3_blocks.envs.scripted import PickAndPlaceScript
from sb3_blocks.models.demos import DEMO_KEY
from sb3_blocks.models.teacher import FUNNEL_SCRIPT_TEACHER, ScriptTeacherTerm, gaussian_kl

#: The default for how much motion noise the rollouts get: the spread of each episode's is
#: drawn uniformly in ``[0, NOISE]`` (0.3: the noisiest episodes fail half their towers).
NOISE = 0.3


def _check_episodes(episodes: Any) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")


#: A step's callback: ``(observation, action, next observation, reward, terminated,
#: truncated, info)``.
StepHook = Callable[[Dict[str, np.ndarray], np.ndarray, Dict[str, np.ndarray], float, bool, bool, Dict[str, Any]], None]


def collect_states(
    env: gym.Env,
    actor_for: Callable[[int], Callable[[Dict[str, np.ndarray]], np.ndarray]],
    episodes: int,
    seed: int = 0,
    on_step: Optional[StepHook] = None,
) -> Tuple[Dict[str, np.ndarray], float]:
    """The states visited in ``episodes`` episodes of ``env`` (each to its end): episode ``k``
    starts from ``env.reset(seed=seed + k)`` and ``actor_for(k)`` acts in it.

    :param env: a FetchBlockConstruction env with the Dictstate layout, with its time limit
    :param actor_for: episode index -> a function from an observation to an action
    :param episodes: how many episodes (>= 1)
    :param seed: the first reset seed
    :param on_step: called after every step with the transition (e.g.
        :meth:`DemonstrationBuffer.add`)
    :return: ``(observations, success)``: each observation key's states stacked ``(S, ...)``
        as float32, in the order visited, and the share of the episodes solved at their end
    :raises ValueError: for ``episodes < 1``
    """
    _check_episodes(episodes)
    states: Dict[str, List[np.ndarray]] = {}
    solved = 0
    for k in range(episodes):
        act = actor_for(k)
        obs, _ = env.reset(seed=seed + k)
        done, info = False, {}  # type: Tuple[bool, Dict[str, Any]]
        while not done:
            for key, value in obs.items():
                states.setdefault(key, []).append(np.asarray(value, dtype=np.float32))
            action = act(obs)
            next_obs, reward, terminated, truncated, info = env.step(action)
            if on_step is not None:
                on_step(obs, action, next_obs, float(reward), terminated, truncated, info)
            obs, done = next_obs, terminated or truncated
        solved += bool(info.get("is_success", False))
    return {key: np.stack(values) for key, values in states.items()}, solved / episodes


def collect_script_states(
    env: gym.Env,
    episodes: int,
    noise: float = NOISE,
    seed: int = 0,
    funnel: bool = True,
    on_step: Optional[StepHook] = None,
) -> Tuple[Dict[str, np.ndarray], float]:
    """:func:`collect_states` with the script acting, with motion noise of a spread drawn
    uniformly in ``[0, noise]`` for each episode (the script's seed ``seed + k``).

    :param noise: the largest spread of the motion noise (>= 0)
    :param funnel: drive with the script's teaching version (``PickAndPlaceScript(funnel=True)``)
    :param on_step: as in :func:`collect_states`
    :raises ValueError: for ``episodes < 1`` or a negative ``noise``
    """
    _check_episodes(episodes)
    if not noise >= 0:
        raise ValueError(f"noise must be >= 0 (the largest spread of the script's motion noise), got {noise!r}")
    table = float(getattr(env.unwrapped, "height_offset", PickAndPlaceScript().table_height))
    spreads = np.random.default_rng(seed).uniform(0.0, noise, episodes)

    def script(k: int) -> Callable[[Dict[str, np.ndarray]], np.ndarray]:
        return PickAndPlaceScript(noise=float(spreads[k]), seed=seed + k, table_height=table, funnel=funnel)

    return collect_states(env, script, episodes, seed, on_step)


class DemonstrationBuffer:
    """SB3's ``HerReplayBuffer`` filled with the script's transitions as they are collected
    (pass :meth:`add` as ``on_step``), for a SAC run to start with
    (``python -m sb3_blocks.train --replay-buffer``, which recomputes the stored rewards
    under its own env's reward).  Each stored info carries ``info["scripted"] = True``
    (:data:`sb3_blocks.models.demos.DEMO_KEY`: the steps count as demonstrations for
    ``bc_coef``) and ``TimeLimit.truncated`` as SB3's vectorised envs set it (a step cut by the
    time limit is no terminal state for the TD target).  The stored action is the executed,
    noisy one.

    :param env: the env the transitions come from (its spaces; the buffer relabels with its
        ``compute_reward`` until a run gives it its own env)
    :param size: the buffer's capacity in transitions: those collected plus room for the
        run's own, which overwrite the oldest once it is full
    :param n_sampled_goal: HER's relabelled goals per real one (SB3's argument)
    :param goal_selection_strategy: HER's strategy (SB3's argument)
    """

    def __init__(
        self, env: gym.Env, size: int, n_sampled_goal: int = 4, goal_selection_strategy: str = "future"
    ) -> None:
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise ValueError(f"the buffer's size must be a positive integer, got {size!r}")
        self.key = DEMO_KEY
        self.buffer = HerReplayBuffer(
            int(size),
            env.observation_space,  # type: ignore[arg-type]
            env.action_space,
            DummyVecEnv([lambda: env]),
            device="cpu",
            n_sampled_goal=n_sampled_goal,
            goal_selection_strategy=goal_selection_strategy,
            copy_info_dict=True,
        )

    def add(
        self,
        obs: Dict[str, np.ndarray],
        action: np.ndarray,
        next_obs: Dict[str, np.ndarray],
        reward: float,
        terminated: bool,
        truncated: bool,
        info: Dict[str, Any],
    ) -> None:
        """Store one transition (the arguments of :data:`StepHook`).

        :raises ValueError: when the buffer is full (a demonstration would be overwritten)
        """
        if self.buffer.full:
            raise ValueError(
                f"the demonstration buffer is full ({self.buffer.buffer_size} transitions); give it a larger size"
            )
        stored = dict(info, **{self.key: True, "TimeLimit.truncated": bool(truncated and not terminated)})
        self.buffer.add(
            {key: np.asarray(value)[None] for key, value in obs.items()},
            {key: np.asarray(value)[None] for key, value in next_obs.items()},
            np.asarray(action, dtype=np.float32)[None],
            np.asarray([reward], dtype=np.float32),
            np.asarray([terminated or truncated]),
            [stored],
        )

    def save(self, path: Any) -> None:
        """Pickle the buffer (SB3's ``save_to_pkl``) to ``path``, which must not exist.

        :raises FileExistsError: when ``path`` exists
        """
        if Path(path).exists():
            raise FileExistsError(f"{path} exists; give another path or remove it")
        save_to_pkl(path, self.buffer)


def collect_policy_states(
    env: gym.Env, model: Any, episodes: int, seed: int = 0, deterministic: bool = False
) -> Tuple[Dict[str, np.ndarray], float]:
    """:func:`collect_states` with ``model``'s policy acting (its samples by default: the states
    a learner reaches, to be labelled by the script, DAgger's aggregation step).  The model is
    reseeded with ``seed`` first (``model.set_random_seed``: torch's global generator too), so
    that the samples repeat."""
    model.set_random_seed(seed)

    def policy(k: int) -> Callable[[Dict[str, np.ndarray]], np.ndarray]:
        return lambda obs: model.predict(obs, deterministic=deterministic)[0]

    return collect_states(env, policy, episodes, seed)


def script_labels(
    observations: Dict[str, np.ndarray], teacher: str = FUNNEL_SCRIPT_TEACHER, chunk: int = 4096
) -> Tuple[Tensor, Tensor]:
    """The script teacher's Gaussian ``(mean, log_std)``, each ``(S, 4)``, on stacked states
    (:meth:`~sb3_blocks.models.teacher.ScriptTeacherTerm.gaussian`, ``chunk`` states at a time).

    :param observations: as :func:`collect_script_states` returns them
    :param teacher: ``"script:funnel"`` (the default) or ``"script"``
    """
    term = ScriptTeacherTerm(1.0, name=teacher)
    size = len(next(iter(observations.values())))
    means, log_stds = [], []
    for start in range(0, size, chunk):
        batch = {key: torch.as_tensor(value[start : start + chunk]) for key, value in observations.items()}
        mean, log_std = term.gaussian(batch)
        means.append(mean)
        log_stds.append(log_std)
    return torch.cat(means), torch.cat(log_stds)


def velocity_mask(observation_dim: int) -> np.ndarray:
    """Which entries of a Dictstate ``observation`` of size ``observation_dim`` are velocities:
    the gripper's and the fingers' (:data:`~sb3_blocks.envs.layout.ROBOT_VELOCITIES`) and
    every block slot's (:data:`~sb3_blocks.envs.layout.BLOCK_VELOCITIES`).

    :raises ValueError: for a size that is not ``10 + 15 M``
    """
    slots, rest = divmod(observation_dim - ROBOT_OBS_DIM, BLOCK_OBS_DIM)
    if rest or slots < 0:
        raise ValueError(
            f"an observation of {observation_dim} entries is not {ROBOT_OBS_DIM} + {BLOCK_OBS_DIM} x block slots"
        )
    mask = np.zeros(observation_dim, dtype=bool)
    mask[list(ROBOT_VELOCITIES)] = True
    for k in range(slots):
        mask[[ROBOT_OBS_DIM + BLOCK_OBS_DIM * k + i for i in BLOCK_VELOCITIES]] = True
    return mask


def drop_velocities(observation: Tensor, rows: Tensor, mask: Tensor) -> Tensor:
    r"""``observation`` with the velocities (``mask``, :func:`velocity_mask`) of the ``rows``
    set to 0: the same positions with the robot and the blocks at rest, a state the env can
    be in and whose script label is the same (the script reads no velocity).

    Why: along the script's paths the velocity tells the next action (it is the last one), so
    a clone learns to go on as it goes; at a start at rest it must choose from the positions,
    and on crowded starts it chose the wrong block first (BENCHMARKS.md, fiftieth session:
    the wide clone's first action agreed with the script's, cosine of the motion, 0.16 on
    crowded training starts, 0.84 on the others).

    :param observation: ``(B, D)``
    :param rows: ``(B,)`` bool, the states to put at rest
    :param mask: ``(D,)`` bool
    :return: a new tensor; ``observation`` is left as it is
    """
    return observation.masked_fill(rows[:, None] & mask[None, :], 0.0)


def clone_script(
    model: Any,
    observations: Dict[str, np.ndarray],
    labels: Tuple[Tensor, Tensor],
    updates: int,
    batch_size: int = 256,
    seed: int = 0,
    log_every: int = 500,
    on_log: Optional[Callable[[int, float], None]] = None,
    learning_rate: Optional[Schedule] = None,
    done: int = 0,
    total: Optional[int] = None,
    average: Optional[AveragedModel] = None,
    velocity_dropout: float = 0.0,
) -> List[Tuple[int, float]]:
    """Fit ``model``'s actor to the labels (the module's loss), ``updates`` Adam steps with its
    own optimizer; the actor is in training mode meanwhile (its node normaliser, if any,
    gathers statistics) and in evaluation mode after.  A fit in several calls (e.g. with
    evaluations between them) passes ``done`` and ``total`` so that a schedule runs over the
    whole fit.

    :param model: a squashed-Gaussian SB3 model (SAC, TQC, GraphSAC) on the states' spaces
    :param observations: stacked states (:func:`collect_script_states`)
    :param labels: their teacher Gaussian (:func:`script_labels`)
    :param updates: number of steps (>= 1)
    :param batch_size: states per step, drawn uniformly with replacement
    :param seed: seed of the draws
    :param log_every: every this many steps the step's KL is recorded (and ``on_log`` called)
    :param on_log: called with ``(step, kl)`` at each record
    :param learning_rate: an SB3 schedule of Adam's learning rate (a function of the progress
        remaining, 1 at the fit's first update, ``1 / total`` at its last); ``None`` leaves the
        optimizer's rate as it is
    :param done: updates of the fit before this call (the schedule's progress)
    :param total: updates of the whole fit (default ``done + updates``)
    :param average: an average of the actor's weights (:func:`actor_average`), updated after
        every step
    :param velocity_dropout: the share of the batch's states whose velocities (robot and
        blocks, :func:`velocity_mask`) are set to 0 (:func:`drop_velocities`), drawn anew at
        every step with a generator of its own (the batches are the same for every share)
    :return: the records ``[(step, kl), ...]`` (``step`` counted from this call's start)
    :raises ValueError: for ``updates`` or ``batch_size`` < 1, labels of another length,
        ``done + updates`` past ``total``, or a ``velocity_dropout`` outside ``[0, 1]``
    """
    if not 0.0 <= velocity_dropout <= 1.0:
        raise ValueError(f"velocity_dropout must be in [0, 1], got {velocity_dropout!r}")
    for name, value in (("updates", updates), ("batch_size", batch_size), ("log_every", log_every)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    total = done + updates if total is None else total
    if done < 0 or done + updates > total:
        raise ValueError(f"updates {done} to {done + updates} are outside the fit's {total}")
    mean_t, log_std_t = labels
    size = len(next(iter(observations.values())))
    if mean_t.shape[0] != size:
        raise ValueError(f"{mean_t.shape[0]} labels for {size} states")
    actor, device = model.actor, model.device
    states = {key: torch.as_tensor(value, device=device) for key, value in observations.items()}
    mean_t, log_std_t = mean_t.to(device), log_std_t.to(device)
    rng = np.random.default_rng(seed)
    dropout_rng = np.random.default_rng([seed, 1])
    moving = torch.as_tensor(velocity_mask(states["observation"].shape[-1]), device=device)
    records: List[Tuple[int, float]] = []
    actor.set_training_mode(True)
    for step in range(1, updates + 1):
        if learning_rate is not None:
            update_learning_rate(actor.optimizer, learning_rate(1.0 - (done + step - 1) / total))
        index = torch.as_tensor(rng.integers(0, size, batch_size), device=device)
        batch = {key: value[index] for key, value in states.items()}
        if velocity_dropout > 0.0:
            rows = torch.as_tensor(dropout_rng.random(batch_size) < velocity_dropout, device=device)
            batch["observation"] = drop_velocities(batch["observation"], rows, moving)
        mean, log_std, _ = actor.get_action_dist_params(batch)
        loss = gaussian_kl(mean_t[index], log_std_t[index], mean, log_std).mean()
        actor.optimizer.zero_grad()
        loss.backward()
        actor.optimizer.step()
        if average is not None:
            average.update_parameters(actor)
        if step % log_every == 0 or step == updates:
            records.append((step, float(loss.item())))
            if on_log is not None:
                on_log(step, records[-1][1])
    actor.set_training_mode(False)
    return records


def actor_average(model: Any, decay: float) -> AveragedModel:
    r"""An exponential moving average of ``model``'s actor, weights and buffers (the node
    normaliser's statistics too): after each update :math:`\bar\theta \leftarrow d\,
    \bar\theta + (1 - d)\,\theta`, :math:`\bar\theta` being the weights after the
    first update (torch's ``AveragedModel`` copies the first weights it is given).

    :param model: an SB3 model with an ``actor``
    :param decay: :math:`d`, in ``[0, 1)``
    :return: the average (pass it to :func:`clone_script`, copy it back by :func:`use_average`)
    :raises ValueError: for a decay outside ``[0, 1)``
    """
    if not 0.0 <= decay < 1.0:
        raise ValueError(f"the average's decay must be in [0, 1), got {decay!r}")
    return AveragedModel(model.actor, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


def use_average(model: Any, average: AveragedModel) -> Dict[str, Tensor]:
    """Copy the averaged weights into ``model``'s actor.

    :param model: the model whose actor ``average`` averages
    :param average: from :func:`actor_average`
    :return: the actor's weights before the copy (``model.actor.load_state_dict`` restores them)
    """
    previous = {key: value.clone() for key, value in model.actor.state_dict().items()}
    model.actor.load_state_dict(average.module.state_dict())
    return previous


__all__ = [
    "NOISE",
    "DemonstrationBuffer",
    "StepHook",
    "actor_average",
    "use_average",
    "clone_script",
    "drop_velocities",
    "velocity_mask",
    "collect_policy_states",
    "collect_script_states",
    "collect_states",
    "script_labels",
]
