"""What a new run starts from, other than random weights and an empty buffer.

* :func:`start_from` (``-i``): a saved model's policy, optimizer states and alpha, with
  :func:`transfer_state`, which also serves the curriculum when a stage changes the number
  of blocks (a new model for another observation space, the same weights); from a model of
  the other squashed-Gaussian algorithm (SAC <-> TQC), its actor and alpha only
  (:func:`transfer_actor`);
* :func:`load_buffer` (``--replay-buffer``): a saved replay buffer, checked against the run's
  spaces (widened to more block slots where the env's are padded), and :func:`hand_over`,
  which carries a HER buffer into a new env (also at a stage advance), its stored rewards
  recomputed under the new env's reward (:func:`recompute_rewards`);
* :func:`distill_from` (``-i`` with ``--distill-steps``): a saved model's actor and critics
  distilled into the run's networks of another architecture on the run's buffer
  (:mod:`~sb3_blocks.training.distillation`);
* :func:`trained_agent_path` and :func:`replay_buffer_path`: what the two CLI arguments name.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Type

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.models.algorithms import algorithms, load_networks, saved_algorithm
from sb3_blocks.models.widening import widen_moments, widen_state_dict, widened_parameters
from sb3_blocks.resources import ResourceError, model_argument
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.distillation import DistillationReport, distill
from sb3_blocks.training.slots import widen_buffer, widening_problem

#: Parameters a target may have that its source lacks: they keep their initial values (the
#: zero gates of ``residual="gated"``, with which the network computes what it did without).
NEW_PARAMETER_SUFFIXES = ("residual_gate",)


def _is_new_parameter(name: str) -> bool:
    return name.rsplit(".", 1)[-1] in NEW_PARAMETER_SUFFIXES


def _load_policy(source: Any, target: Any) -> Dict[str, int]:
    """Load ``source``'s weights into ``target``, widened where ``target``'s MLP heads are
    wider (:mod:`~sb3_blocks.models.widening`); returns the widened parameters."""
    widened = widened_parameters(source, target)
    state = widen_state_dict(source, target) if widened else source.state_dict()
    missing, unexpected = target.load_state_dict(state, strict=False)
    wrong = [key for key in missing if not _is_new_parameter(key)] + list(unexpected)
    if wrong:
        raise KeyError(f"state dict keys that do not match: {', '.join(wrong[:5])}")
    return widened


def _load_optimizer(source: Any, target: Any, source_module: Any, target_module: Any) -> None:
    """Optimizer state by parameter name, so that a target with extra (new) parameters gets
    the source's moments for every parameter they share and fresh ones for the others, and a
    widened parameter its old moments in the old entries (:func:`~sb3_blocks.models.widening.widen_moments`)."""
    source_params = dict(source_module.named_parameters())
    target_params = dict(target_module.named_parameters())
    source_names, target_names = list(source_params), list(target_params)
    shapes_differ = any(
        tuple(source_params[name].shape) != tuple(target_params[name].shape)
        for name in source_names
        if name in target_params
    )
    if source_names == target_names and not shapes_differ:
        target.load_state_dict(source.state_dict())
        return
    extra = [name for name in target_names if name not in source_names]
    if [name for name in source_names if name not in target_names] or not all(map(_is_new_parameter, extra)):
        raise KeyError(f"optimizer parameters that do not match: {sorted(set(source_names) ^ set(target_names))[:5]}")
    state = source.state_dict()
    if len(state["param_groups"]) != 1 or len(target.param_groups) != 1:
        raise KeyError("cannot map optimizer state with several parameter groups onto new or wider parameters")
    index = {name: i for i, name in enumerate(source_names)}
    remapped = {}
    for new, name in enumerate(target_names):
        moments = state["state"].get(index.get(name, -1))
        if moments is None:
            continue
        old_shape, new_shape = tuple(source_params[name].shape), tuple(target_params[name].shape)
        remapped[new] = moments if old_shape == new_shape else widen_moments(moments, old_shape, new_shape)
    group = dict(state["param_groups"][0], params=list(range(len(target_names))))
    target.load_state_dict({"state": remapped, "param_groups": [group]})


def transfer_state(source: BaseAlgorithm, target: BaseAlgorithm) -> Dict[str, int]:
    """Copy everything a save holds (policy with target networks, every optimizer, alpha)
    and the counters from ``source`` to ``target`` (e.g. a model built for another N).

    The target's policy may have parameters the source's lacks if they are new zero gates
    (:data:`NEW_PARAMETER_SUFFIXES`, ``residual="gated"``): they keep their initial values
    and start with fresh optimizer moments, so a model trained without residual rounds goes
    on, with the same function, in a run that has them.  Its MLP heads may be wider (a
    larger ``net_arch``): the weights are widened so that it computes the same function
    (:mod:`~sb3_blocks.models.widening`), the Adam moments with them.  A target with a fixed
    entropy coefficient (``ent_coef`` a number) keeps it: the source's automatic coefficient
    and its optimizer are not copied.

    :param source: the model whose state is copied
    :param target: the model that receives it
    :return: the target's widened policy parameters (name: output dimension), empty when
        the shapes match
    :raises KeyError: for parameters that match by neither name nor rule
    :raises ValueError: for shapes that differ other than by wider MLP heads
    """
    widened: Dict[str, int] = {}
    state_dicts, variables = source._get_torch_save_params()
    fixed_alpha = getattr(target, "log_ent_coef", None) is None
    for name in state_dicts:
        if fixed_alpha and name == "ent_coef_optimizer":
            continue
        src: Any = source
        dst: Any = target
        for part in name.split("."):
            src, dst = getattr(src, part), getattr(dst, part)
        if name == "policy":
            widened = _load_policy(src, dst)
        elif name.endswith(".optimizer"):
            owner = name.rsplit(".", 1)[0]
            _load_optimizer(src, dst, getattr(source, owner), getattr(target, owner))
        else:
            dst.load_state_dict(src.state_dict())
    for name in variables:
        if fixed_alpha and name == "log_ent_coef":
            continue
        getattr(target, name).data.copy_(getattr(source, name).data)
    for name in ("num_timesteps", "_n_updates", "_episode_num"):
        setattr(target, name, getattr(source, name))
    return widened


def trained_agent_path(path: Optional[str]) -> Optional[Path]:
    """The model file of ``-i``: an existing file (SB3's ``load`` also accepts it without
    ``.zip``) wins, else the name of a pretrained model.

    :param path: the ``-i`` argument, or None
    :raises ConfigError: for a missing file or an unknown pretrained model's name
    """
    if path is None:
        return None
    try:
        path = model_argument(path)
    except ResourceError as error:
        raise ConfigError(f"trained agent not found: {error}") from error
    for candidate in (Path(path), Path(f"{path}.zip")):
        if candidate.is_file():
            return candidate
    raise ConfigError(
        f"trained agent not found: {path} (give a model .zip, e.g. RUN_DIR/model.zip, or a pretrained model's name)"
    )


def transfer_actor(source: BaseAlgorithm, target: BaseAlgorithm) -> Dict[str, int]:
    """Copy the actor (weights, running statistics, optimizer state) and the entropy
    coefficient (with its optimizer, where both learn it) from ``source`` to ``target``, two
    algorithms with squashed-Gaussian actors of the same architecture (SAC and TQC); the
    target's critics keep their own (fresh) weights.

    :param source: the model whose actor is copied
    :param target: the model that receives it
    :return: the target actor's widened parameters (a wider ``net_arch``; see
        :func:`transfer_state`), empty when the shapes match
    :raises KeyError: when the actors' parameters differ
    :raises ValueError: for shapes that differ other than by wider MLP heads
    """
    widened = _load_policy(source.actor, target.actor)  # type: ignore[attr-defined]
    _load_optimizer(source.actor.optimizer, target.actor.optimizer, source.actor, target.actor)  # type: ignore[attr-defined]
    source_coef, target_coef = getattr(source, "log_ent_coef", None), getattr(target, "log_ent_coef", None)
    if source_coef is not None and target_coef is not None:
        target_coef.data.copy_(source_coef.data)
        source_optimizer = getattr(source, "ent_coef_optimizer", None)
        target_optimizer = getattr(target, "ent_coef_optimizer", None)
        if source_optimizer is not None and target_optimizer is not None:
            target_optimizer.load_state_dict(source_optimizer.state_dict())
    return widened


def start_from(model: BaseAlgorithm, path: Path, algo_class: Type[BaseAlgorithm], device: str) -> Optional[str]:
    """Load the saved model at ``path`` into ``model``: policy (target networks and running
    statistics included), optimizer states and alpha; the step counters restart at 0 and the
    replay buffer stays empty.  A model for another number of blocks fits as long as the
    policy's parameters do not depend on it (the graph policy).

    A model of the other squashed-Gaussian algorithm (a SAC model for a TQC run, or a TQC
    model for a SAC run) gives its actor, the actor's optimizer state and alpha
    (:func:`transfer_actor`); the critics start fresh, so such a run wants
    ``critic_warmup_steps`` and a replay buffer (``--replay-buffer``) to fit them on first.

    A run whose ``net_arch`` is wider than the saved model's starts from the saved model's
    function: its MLP heads are widened with the new units' outgoing weights at 0
    (:mod:`~sb3_blocks.models.widening`), and a line says so.

    Security: the model zip is a pickle, and loading it runs the code it holds; start only
    from models you trust.

    :param model: the new run's model, which receives the state
    :param path: the saved model's zip
    :param algo_class: the run's algorithm
    :param device: torch device to load onto
    :return: a line saying what was taken when only the actor was, or what was widened,
        else None
    :raises ConfigError: when the zip cannot be loaded or does not fit ``model``'s policy
    """
    try:
        source_class = algorithms().get(saved_algorithm(path) or "", algo_class)
        gaussian = tuple(algo for name, algo in algorithms().items() if name in ("sac", "tqc"))
        actor_only = (
            source_class is not algo_class
            and issubclass(source_class, gaussian)
            and issubclass(algo_class, gaussian)
            and not issubclass(algo_class, source_class)
        )
        source = load_networks(source_class if actor_only else algo_class, path, device)
    except Exception as error:
        first = str(error).splitlines()[0] if str(error) else ""
        raise ConfigError(
            f"cannot load trained agent {path} as {algo_class.__name__}: {type(error).__name__}: {first}"
        ) from error
    try:
        widened = transfer_actor(source, model) if actor_only else transfer_state(source, model)
    except (RuntimeError, AttributeError, KeyError, ValueError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise ConfigError(
            f"trained agent {path} does not fit this run's policy (policy class, policy_kwargs or, for a "
            f"policy that is not N-independent, the number of blocks differ): {type(error).__name__}: {first}; "
            "to start networks of another architecture from it, distil it (--distill-steps with --replay-buffer)"
        ) from error
    model.num_timesteps = model._n_updates = model._episode_num = 0
    lines = []
    if actor_only:
        lines.append(
            f"trained agent {path} is a {source_class.__name__} model: this {algo_class.__name__} run takes its "
            "actor, the actor's optimizer state and the entropy coefficient; its critics start fresh "
            f"(critic_warmup_steps: {getattr(model, 'critic_warmup_steps', 0)})"
        )
    if getattr(source, "log_ent_coef", None) is not None and getattr(model, "log_ent_coef", None) is None:
        lines.append(
            f"trained agent {path} learned its entropy coefficient: this run keeps its fixed ent_coef "
            f"{getattr(model, 'ent_coef', None)} instead"
        )
    if widened:
        lines.append(
            f"trained agent {path} has narrower MLP heads than this run's net_arch: {len(widened)} parameters "
            "widened, the new units' outgoing weights at 0, so the run starts from the same function"
        )
    return "; ".join(lines) or None


def distill_from(
    model: BaseAlgorithm,
    path: Path,
    algo_class: Type[BaseAlgorithm],
    device: str,
    steps: int,
    learning_rate: float = 1e-3,
    log: Optional[Callable[[str], None]] = None,
) -> DistillationReport:
    """Distil the saved model at ``path`` into ``model``'s networks on ``model``'s replay
    buffer (:func:`~sb3_blocks.training.distillation.distill`): for a run whose networks the
    saved weights do not fit.  Load the buffer first.

    Security: the model zip is a pickle, and loading it runs the code it holds.

    :param model: the new run's model, with its replay buffer filled
    :param path: the saved model's zip, of the run's algorithm
    :param algo_class: the run's algorithm
    :param device: torch device to load onto
    :param steps: distillation steps
    :param learning_rate: distillation's initial Adam step size
    :param log: called with progress lines
    :return: the distillation's report
    :raises ConfigError: when the zip cannot be loaded, is another algorithm's, or cannot be
        distilled into ``model`` (another action space or number of critic outputs)
    """
    source_class = algorithms().get(saved_algorithm(path) or "", algo_class)
    if not issubclass(algo_class, source_class) and not issubclass(source_class, algo_class):
        raise ConfigError(
            f"--distill-steps distils a model of the run's algorithm; {path} is a {source_class.__name__} model, "
            f"the run's is {algo_class.__name__}"
        )
    try:
        teacher = load_networks(source_class, path, device)
    except Exception as error:
        first = str(error).splitlines()[0] if str(error) else ""
        raise ConfigError(f"cannot load trained agent {path}: {type(error).__name__}: {first}") from error
    try:
        report = distill(teacher, model, steps=steps, learning_rate=learning_rate, log=log)
    except ValueError as error:
        raise ConfigError(f"cannot distil {path} into this run's model: {error}") from error
    model.num_timesteps = model._n_updates = model._episode_num = 0
    return report


def hand_over(buffer: HerReplayBuffer, env: VecEnv) -> int:
    """Carry a HER buffer into a new env: end its unfinished episodes where they stop (SB3's
    ``truncate_last_trajectory``; the new env starts new ones), recompute the stored rewards
    with ``env``'s ``compute_reward`` (:func:`recompute_rewards`), and relabel with it from
    now on.

    :param buffer: the buffer to carry over
    :param env: the env that fills and relabels it from now on
    :return: how many stored rewards the new env's reward changed
    """
    with warnings.catch_warnings():  # ending the unfinished episodes is intended here
        warnings.simplefilter("ignore", UserWarning)
        buffer.truncate_last_trajectory()
    buffer.env = env
    return recompute_rewards(buffer, env)


def recompute_rewards(buffer: HerReplayBuffer, env: VecEnv, chunk: int = 65536) -> int:
    """Give every stored transition the reward ``env`` pays for it:
    ``compute_reward(next achieved goal, desired goal, info)``, as SB3's HER computes the
    rewards of relabelled goals.  SB3 samples a transition with its real goal at the reward
    stored when it was collected, so without this a buffer carried into an env of another
    reward (a stage that changes ``reward_type``, ``distance_threshold`` or a reward option)
    would train on two rewards at once: the old one for real goals, the new one for
    relabelled goals.

    :param buffer: a HER buffer; its ``rewards`` are overwritten in place
    :param env: the env whose ``compute_reward`` (of its first sub-env) gives the rewards
    :param chunk: transitions per ``compute_reward`` call
    :return: how many stored rewards changed
    """
    size = buffer.size()
    changed = 0
    for start in range(0, size, chunk):
        stop = min(size, start + chunk)
        achieved = buffer.next_observations["achieved_goal"][start:stop]
        desired = buffer.observations["desired_goal"][start:stop]
        count = achieved.shape[0] * achieved.shape[1]
        infos = list(buffer.infos[start:stop].reshape(-1)) if buffer.copy_info_dict else [{} for _ in range(count)]
        rewards = env.env_method(
            "compute_reward",
            achieved.reshape(count, *achieved.shape[2:]),
            desired.reshape(count, *desired.shape[2:]),
            infos,
            indices=[0],
        )[0]
        stored = buffer.rewards[start:stop]
        new = np.asarray(rewards, dtype=stored.dtype).reshape(stored.shape)
        changed += int(np.count_nonzero(new != stored))
        buffer.rewards[start:stop] = new
    return changed


def replay_buffer_path(path: Optional[str]) -> Optional[Path]:
    """The buffer file of ``--replay-buffer``: a file, a checkpoint folder's buffer, or the
    buffer of a run folder's latest complete checkpoint.

    :param path: the ``--replay-buffer`` argument, or None
    :raises ConfigError: when no buffer file is found there
    """
    if path is None:
        return None
    given = Path(path)
    if given.is_file():
        return given
    if (given / ckpt.BUFFER_FILE).is_file():
        ckpt.read_manifest(given)  # a checkpoint folder: its files must match its manifest
        return given / ckpt.BUFFER_FILE
    latest = ckpt.latest_checkpoint(given) if given.is_dir() else None
    if latest is not None and (latest / ckpt.BUFFER_FILE).is_file():
        return latest / ckpt.BUFFER_FILE
    raise ConfigError(
        f"replay buffer not found: {path} (give a {ckpt.BUFFER_FILE}, a checkpoint folder or a run folder "
        "with a complete checkpoint)"
    )


def load_buffer(model: BaseAlgorithm, path: Path) -> int:
    """Give ``model`` the replay buffer saved at ``path``, checked against its spaces.  A buffer
    of fewer block slots than the env's padded observations is widened to them
    (:func:`~sb3_blocks.training.slots.widen_buffer`).  A HER buffer takes ``model``'s env
    (:func:`hand_over`): its stored rewards are recomputed under that env's reward, it samples
    its relabelled rewards from it from now on, and its unfinished last episode is marked as
    ended where it stops (SB3's ``truncate_last_trajectory``).  The buffer keeps its own capacity (its
    ``buffer_size``, not the config's).

    Security: the buffer file is a pickle, and loading it runs the code it holds.

    :param model: an off-policy model
    :param path: the buffer file
    :return: how many stored rewards the run's env changed (0 for a buffer that is not HER's)
    :raises ConfigError: when the file is no replay buffer, or is one of another class, action
        space, or observation space that cannot be widened to the env's, or a HER buffer without
        stored infos for a run whose buffer must store them (``copy_info_dict``)
    """
    if not isinstance(model, OffPolicyAlgorithm):
        raise ConfigError(f"--replay-buffer needs an off-policy algorithm, not {type(model).__name__}")
    try:
        buffer = load_from_pkl(path)
    except Exception as error:
        raise ConfigError(f"cannot load replay buffer {path}: {type(error).__name__}: {error}") from error
    expected = model.replay_buffer_class
    if not isinstance(buffer, ReplayBuffer) or (expected is not None and not isinstance(buffer, expected)):
        name = expected.__name__ if expected is not None else "a ReplayBuffer"
        raise ConfigError(f"{path} holds a {type(buffer).__name__}, but this run's replay buffer class is {name}")
    if buffer.action_space != model.action_space:
        raise ConfigError(
            f"replay buffer {path} does not fit this run's env: its action_space is {buffer.action_space}, "
            f"the env's {model.action_space}"
        )
    if buffer.observation_space != model.observation_space:
        problem = widening_problem(buffer.observation_space, model.observation_space)
        if problem is not None or not isinstance(buffer, DictReplayBuffer):
            raise ConfigError(
                f"replay buffer {path} does not fit this run's env: its observation_space is "
                f"{buffer.observation_space}, the env's {model.observation_space} ({problem or 'not a Dict buffer'})"
            )
        widen_buffer(buffer, model.observation_space)
    if buffer.n_envs != model.n_envs:
        raise ConfigError(f"replay buffer {path} was filled by {buffer.n_envs} env(s), this run has {model.n_envs}")
    infos_needed = bool(model.replay_buffer_kwargs.get("copy_info_dict"))
    if isinstance(buffer, HerReplayBuffer) and infos_needed and not buffer.copy_info_dict:
        raise ConfigError(
            f"replay buffer {path} stores no infos (copy_info_dict False), but this run reads them "
            "(a held_penalty or release_bonus reward, or bc_coef > 0): start without --replay-buffer"
        )
    model.replay_buffer = buffer
    if isinstance(buffer, HerReplayBuffer):
        assert model.env is not None, "the model has its env before a buffer is loaded"
        return hand_over(buffer, model.env)
    return 0


__all__ = [
    "NEW_PARAMETER_SUFFIXES",
    "distill_from",
    "hand_over",
    "load_buffer",
    "recompute_rewards",
    "replay_buffer_path",
    "start_from",
    "trained_agent_path",
    "transfer_state",
]
