"""A SAC model's actor and alpha with fresh critics, saved as a model zip for ``train -i``.

Isolates what fresh critics do to a trained actor (BENCHMARKS.md, forty-first session, run
S1A): the output is a new ``GraphSAC`` on the 3-block stack-True env (padded to 3 slots)
with the source's ``policy_kwargs``, whose actor, actor optimizer state and entropy
coefficient are the source's (:func:`sb3_blocks.training.warm_start.transfer_actor`) and
whose critics are newly initialised.  Nothing is overwritten::

    python benchmarks/fresh_critics.py benchmarks/results/three_block_soup_third_round/model.zip fresh.zip
    python -m sb3_blocks.train -i fresh.zip --replay-buffer RUN ... -params critic_warmup_steps:15000

Model zips are pickles: use only models you trust.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import List, Optional

import gymnasium as gym
import torch

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.models import GraphSAC
from sb3_blocks.models.algorithms import load_networks
from sb3_blocks.training.warm_start import transfer_actor

ENV = "FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1"


def fresh_critics(source: Path, output: Path, seed: int = 5) -> GraphSAC:
    """Save ``source``'s actor and alpha with fresh critics at ``output``; return the model.

    :param source: a GraphSAC model zip
    :param output: the new zip (must not exist)
    :param seed: seed of the critics' initialisation
    :raises FileExistsError: if ``output`` exists
    """
    if output.exists():
        raise FileExistsError(f"{output} exists; give a new path")
    trained = load_networks(GraphSAC, source)
    model = GraphSAC(
        "GraphPolicy", gym.make(ENV, max_blocks=3), policy_kwargs=trained.policy_kwargs, buffer_size=1, seed=seed
    )
    critics = {name: value.clone() for name, value in model.critic.state_dict().items()}
    transfer_actor(trained, model)
    assert all(torch.equal(model.critic.state_dict()[k], v) for k, v in critics.items()), "critics were overwritten"
    model.save(output)
    return model


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="GraphSAC model zip")
    parser.add_argument("output", type=Path, help="new model zip")
    parser.add_argument("--seed", type=int, default=5, help="seed of the fresh critics (default 5)")
    args = parser.parse_args(argv)
    try:
        fresh_critics(args.source, args.output, args.seed)
    except FileExistsError as error:
        parser.error(str(error))
    print(f"saved {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
