"""Weight averaging of saved models: one policy from the last checkpoints of a run
(``python -m sb3_blocks.average``).

Off-policy actors swing from one checkpoint to the next: on the same 100 fresh 3-block
starts, checkpoints of one run 2k-10k env steps apart succeed in 0.32-0.44, and the
evaluation success of a stage moves by ~0.2 between two evaluations (BENCHMARKS.md,
twenty-fourth session).  The mean of the weights of a few consecutive checkpoints (as in
stochastic weight averaging) lies between those swings, and on those starts it did as
well as or better than the checkpoints it came from.

With ``theta_k`` the parameters of model ``k`` of ``K`` (every floating-point tensor of the
policy's ``state_dict``: actor, critics, target critics, input normaliser statistics)::

    theta = (1 / K) * sum_k theta_k

Integer tensors (e.g. a normaliser's step count) are the first model's.  The models must
share their algorithm and policy layout; the result is the first model with ``theta``
loaded, its optimiser states, hyperparameters and step count included (its ``-i`` use
starts a run from the averaged weights).

A greedy soup (Wortsman et al. 2022, "Model soups", Algorithm 1) keeps only the ingredients
that help: the models are ranked by their own held-out score (or taken in the order given),
the soup starts as the best one, and each next model joins it when the mean with it scores at
least as well as the soup without it.  Every score is on the same episodes (the same reset
seeds), so each decision compares the two soups on paired starts.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_blocks.envs import make_env
from sb3_blocks.evaluation.suite import EvaluationError, load_model, policy_for, run_episodes
from sb3_blocks.training.checkpoint import MODEL_FILE, complete_checkpoints

PathLike = Union[str, Path]


def last_checkpoints(run_dir: PathLike, count: int) -> List[Path]:
    """The model zips of the ``count`` newest complete checkpoints of a run, oldest first.

    :param run_dir: a run folder (``.../sac/NAME_1``, with ``checkpoints/``)
    :param count: how many, >= 1
    :raises EvaluationError: when the run has fewer complete checkpoints, naming how many
    """
    if count < 1:
        raise EvaluationError(f"the number of checkpoints to average must be >= 1, got {count}")
    complete = [path / MODEL_FILE for path in itertools.islice(complete_checkpoints(Path(run_dir)), count)]
    if len(complete) < count:
        raise EvaluationError(f"{run_dir} has {len(complete)} complete checkpoint(s), fewer than the {count} asked for")
    return complete[::-1]


def _mean_of(paths: Sequence[PathLike], models: Sequence[BaseAlgorithm]) -> BaseAlgorithm:
    """A new copy of ``models[0]`` (reloaded from ``paths[0]``) holding the mean of the
    models' float tensors; the models themselves are left as they are."""
    first, reference = models[0], models[0].policy.state_dict()
    # a copy of each (``.double()`` of a float64 tensor, e.g. a normaliser's statistics, is the
    # tensor itself, and the sums below would run in the first model's own storage)
    total = {
        name: tensor.to(torch.float64, copy=True)
        for name, tensor in reference.items()
        if torch.is_floating_point(tensor)
    }
    for path, model in zip(paths[1:], models[1:]):
        if type(model) is not type(first) or type(model.policy) is not type(first.policy):
            raise EvaluationError(
                f"{path} is a {type(model).__name__} with {type(model.policy).__name__}, "
                f"{paths[0]} a {type(first).__name__} with {type(first.policy).__name__}: average models of one run"
            )
        state = model.policy.state_dict()
        if state.keys() != reference.keys():
            name = sorted(set(state) ^ set(reference))[0]
            raise EvaluationError(f"{path} and {paths[0]} differ in their policy's tensors (e.g. {name})")
        for name, tensor in total.items():
            if state[name].shape != tensor.shape:
                raise EvaluationError(
                    f"{path}: {name} has shape {tuple(state[name].shape)}, {paths[0]} {tuple(tensor.shape)}"
                )
            tensor += state[name].double()
    averaged = dict(reference)
    for name, tensor in total.items():
        averaged[name] = (tensor / len(models)).to(reference[name].dtype)
    result = load_model(str(paths[0]), str(first.device))
    result.policy.load_state_dict(averaged)
    return result


def average_models(paths: Sequence[PathLike], device: str = "cpu") -> BaseAlgorithm:
    """The mean of the policies of the saved models ``paths`` (see the module docstring).

    :param paths: two or more model zips (or run folders, as :func:`load_model` takes them)
    :param device: where the models are loaded
    :raises EvaluationError: with fewer than two models, or models of different algorithms
        or policy layouts (naming the first file and tensor that differ)
    """
    if len(paths) < 2:
        raise EvaluationError(f"averaging needs two or more models, got {len(paths)}")
    return _mean_of(paths, [load_model(str(path), device) for path in paths])


@dataclasses.dataclass
class SoupStep:
    """One decision of :func:`greedy_soup`.

    :param path: the model tried
    :param own_score: its score alone (``None`` when the order was given)
    :param score: the score of the soup with it (for the first model: its own)
    :param kept: whether it joined the soup
    :param members: how many models the soup holds after this step
    """

    path: str
    own_score: Optional[float]
    score: float
    kept: bool
    members: int


def greedy_soup(
    paths: Sequence[PathLike],
    score: Callable[[BaseAlgorithm], float],
    keep_order: bool = False,
    device: str = "cpu",
    on_step: Optional[Callable[[SoupStep], None]] = None,
    start: int = 0,
) -> Tuple[BaseAlgorithm, List[SoupStep]]:
    """A greedy soup of the saved models ``paths`` (see the module docstring).

    :param paths: two or more model zips (or run folders) of one algorithm and policy layout
    :param score: a model's held-out score, higher is better (e.g. :func:`success_scorer`);
        called with each model alone (unless ``keep_order``) and with each soup tried
    :param keep_order: try the models in the order given, without scoring each alone
        (len(paths) - start fewer scores); with ``start`` 0 the first one starts the soup
    :param device: where the models are loaded
    :param on_step: called with each decision as soon as it is made
    :param start: the first ``start`` models given start the soup together (a soup built
        before, to extend with the others): scored once, as their mean, and never left out;
        0: the best-ranked model starts it
    :return: the soup (the best model alone when no other helped) and the decisions, in the
        order they were made (the starting members first, with the start's score)
    :raises EvaluationError: as :func:`average_models`, and when ``start`` leaves no model
        to try
    """
    if len(paths) < 2:
        raise EvaluationError(f"a greedy soup needs two or more models, got {len(paths)}")
    if not 0 <= start < len(paths):
        raise EvaluationError(f"the soup's start must be 0 to {len(paths) - 1} of the {len(paths)} models, got {start}")
    models = [load_model(str(path), device) for path in paths]
    _mean_of(paths, models)  # the layouts must match before anything is scored
    own: List[Optional[float]] = [None] * len(models)
    rest = list(range(start, len(models)))
    if not keep_order:
        alone = {k: score(models[k]) for k in rest}
        own = [alone.get(k) for k in range(len(models))]
        rest.sort(key=lambda k: -alone[k])  # stable: ties keep the order given
    chosen = list(range(start)) or [rest.pop(0)]
    soup = _mean_of([paths[i] for i in chosen], [models[i] for i in chosen]) if len(chosen) > 1 else models[chosen[0]]
    first_score = own[chosen[0]] if len(chosen) == 1 else None
    best = first_score if first_score is not None else score(soup)
    steps = [SoupStep(str(paths[k]), own[k], best, True, len(chosen)) for k in chosen]
    if on_step is not None:
        for step in steps:
            on_step(step)
    for k in rest:
        trial = chosen + [k]
        candidate = _mean_of([paths[i] for i in trial], [models[i] for i in trial])
        value = score(candidate)
        kept = value >= best
        if kept:
            chosen, best, soup = trial, value, candidate
        steps.append(SoupStep(str(paths[k]), own[k], value, kept, len(chosen)))
        if on_step is not None:
            on_step(steps[-1])
    return soup, steps


def success_scorer(
    env_id: str, episodes: int, seed: int = 0, env_kwargs: Optional[Dict[str, Any]] = None
) -> Callable[[BaseAlgorithm], float]:
    """A score for :func:`greedy_soup`: the success rate of a model's deterministic actions on
    ``episodes`` fresh episodes of ``env_id`` with reset seeds ``seed, seed + 1, ...`` (the
    same episodes for every model scored).

    :param env_id: the held-out env, e.g. a stage's evaluation env
    :param episodes: episodes per score, >= 1
    :param seed: the first reset seed
    :param env_kwargs: the env's constructor arguments (e.g. ``{"max_blocks": 3}``)
    :raises EvaluationError: with fewer than one episode
    """
    if episodes < 1:
        raise EvaluationError(f"a score needs at least one episode, got {episodes}")
    env = make_env(env_id, **dict(env_kwargs or {}))

    def score(model: BaseAlgorithm) -> float:
        played = run_episodes(policy_for(model, env.observation_space), env, episodes, seed)
        return sum(episode.success for episode in played) / episodes

    return score


def save_model(model: BaseAlgorithm, output: PathLike) -> Path:
    """Save ``model`` to ``output`` (``.zip`` added when missing) through a temporary file
    moved into place, so that ``output`` is whole or absent.

    :raises EvaluationError: when ``output`` exists (nothing is overwritten)
    """
    output = zip_path(output)
    if output.exists():
        raise EvaluationError(f"{output} exists; give another --output or remove it")
    output.parent.mkdir(parents=True, exist_ok=True)
    temporary = output.with_name(f".{output.name}.tmp.zip")
    try:
        model.save(temporary)
        temporary.replace(output)
    finally:
        temporary.unlink(missing_ok=True)
    return output


def zip_path(output: PathLike) -> Path:
    """``output`` with ``.zip`` added when it does not end so (as SB3's ``save`` does)."""
    output = Path(output)
    return output if output.suffix == ".zip" else output.with_suffix(output.suffix + ".zip")


def save_average(paths: Sequence[PathLike], output: PathLike, device: str = "cpu") -> Path:
    """Average ``paths`` (:func:`average_models`) and save the result to ``output``, written
    to a temporary file first and moved into place, so that ``output`` is whole or absent.

    :raises EvaluationError: when ``output`` exists (nothing is overwritten)
    """
    if zip_path(output).exists():
        raise EvaluationError(f"{zip_path(output)} exists; give another --output or remove it")
    return save_model(average_models(paths, device), output)
