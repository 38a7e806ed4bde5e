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
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import List, Sequence, Union

import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_blocks.evaluation.suite import EvaluationError, load_model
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


def average_models(paths: Sequence[PathLike], device: str = "cpu") -> BaseAlgorithm:
    """The mean of the policies of the saved models ``paths`` (see the module docstring).

    :param paths: two or more model zips (or run folders, as :func:`load_model` takes them)
    :param device: where the models are loaded
    :raises EvaluationError: with fewer than two models, or models of different algorithms
        or policy layouts (naming the first file and tensor that differ)
    """
    if len(paths) < 2:
        raise EvaluationError(f"averaging needs two or more models, got {len(paths)}")
    models = [load_model(str(path), device) for path in paths]
    first, reference = models[0], models[0].policy.state_dict()
    total = {name: tensor.double() for name, tensor in reference.items() if torch.is_floating_point(tensor)}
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
    first.policy.load_state_dict(averaged)
    return first


def save_average(paths: Sequence[PathLike], output: PathLike, device: str = "cpu") -> Path:
    """Average ``paths`` (:func:`average_models`) and save the result to ``output``, written
    to a temporary file first and moved into place, so that ``output`` is whole or absent.

    :raises EvaluationError: when ``output`` exists (nothing is overwritten)
    """
    output = Path(output)
    if output.suffix != ".zip":
        output = output.with_suffix(output.suffix + ".zip")
    if output.exists():
        raise EvaluationError(f"{output} exists; give another --output or remove it")
    model = average_models(paths, device)
    output.parent.mkdir(parents=True, exist_ok=True)
    temporary = output.with_name(f".{output.name}.tmp.zip")
    try:
        model.save(temporary)
        temporary.replace(output)
    finally:
        temporary.unlink(missing_ok=True)
    return output
