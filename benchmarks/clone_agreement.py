"""How well a model's first actions agree with the funnel script's, on crowded and clear starts.

A clone of the script (``python -m sb3_blocks.imitate``) can learn to go on as it goes: along
the script's paths the velocities in the observation carry the last action, which predicts
the next.  At a start at rest there is no motion to copy, and the first choice (which block
to fetch first) must come from the positions.  This runs the noisy funnel script (as
``imitate`` collects: each episode's noise spread drawn in ``[0, --noise]``, reset seeds
``--seed``, ``--seed + 1``, ...) for ``--episodes`` episodes, and for the first ``--steps``
states of each episode compares the model's deterministic motion with the noiseless
script's label: the cosine of their horizontal (x, y) parts, averaged over the steps, then
over the crowded starts and over the others (``crowded``: as in
``benchmarks/placement_by_block.py``, a block within 7 cm of the table goal of another block
not at its goal).  It prints, for each group, the number of episodes, the mean cosine, and
the share of episodes whose mean cosine is below 0.5 (a first move towards another block)::

    E3=FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    python benchmarks/clone_agreement.py MODEL_ZIP --env $E3 --env-kwargs max_blocks:3 \\
        --episodes 200 --seed 600000 --steps 1

With ``--seed`` the clone's own first seed these are its training episodes' starts (the same
episodes ``imitate`` collected); with another, new layouts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict, List, Optional

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from placement_by_block import CROWDED_RADIUS, DISTANCE_THRESHOLD, crowds_a_table_goal, split_goal  # noqa: E402

import sb3_blocks  # noqa: E402, F401  (registers the envs)
from sb3_blocks.models import GraphSAC  # noqa: E402
from sb3_blocks.training.config import parse_overrides  # noqa: E402
from sb3_blocks.training.imitation import NOISE, collect_script_states, script_labels  # noqa: E402


def agreement(
    model_path: str, env_id: str, env_kwargs: Dict[str, object], episodes: int, seed: int, steps: int, noise: float
) -> Dict[str, List[float]]:
    """The per-episode mean cosines, keyed ``"crowded"`` and ``"clear"``."""
    env = gym.make(env_id, **env_kwargs)
    model = GraphSAC.load(model_path, device="cpu")
    states, _ = collect_script_states(env, episodes, noise, seed)
    labels = torch.tanh(script_labels(states)[0]).numpy()
    with torch.no_grad():
        actions = model.actor({key: torch.as_tensor(value) for key, value in states.items()}, deterministic=True)
    actions = actions.numpy()
    length = env.spec.max_episode_steps if env.spec is not None else None
    if not length or len(actions) != episodes * length:
        raise SystemExit(f"clone_agreement.py: error: {env_id} must end its episodes at a time limit")
    rest = float(env.unwrapped.height_offset)  # type: ignore[attr-defined]
    result: Dict[str, List[float]] = {"crowded": [], "clear": []}
    for k in range(episodes):
        first = k * length
        goals, _ = split_goal(states["desired_goal"][first])
        blocks, _ = split_goal(states["achieved_goal"][first])
        n = int(states["block_mask"][first].sum()) if "block_mask" in states else len(goals)
        goals, blocks = goals[:n], blocks[:n]
        misplaced = np.flatnonzero(np.linalg.norm(blocks - goals, axis=-1) >= DISTANCE_THRESHOLD).tolist()
        crowded = crowds_a_table_goal(goals, rest, blocks, range(n), misplaced, CROWDED_RADIUS)
        a, b = actions[first : first + steps, :2], labels[first : first + steps, :2]
        cosine = (a * b).sum(axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-9)
        result["crowded" if crowded else "clear"].append(float(cosine.mean()))
    return result


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="a GraphSAC model zip")
    p.add_argument("--env", required=True, help="a FetchBlockConstruction env id")
    p.add_argument("--env-kwargs", nargs="*", default=[], help="key:value env arguments")
    p.add_argument("--episodes", type=int, default=200, help="scripted episodes (default 200)")
    p.add_argument("--seed", type=int, default=0, help="first reset seed (default 0)")
    p.add_argument("--steps", type=int, default=1, help="first states of each episode compared (default 1)")
    p.add_argument("--noise", type=float, default=NOISE, help=f"largest noise spread (default {NOISE})")
    args = p.parse_args(argv)
    if args.steps < 1 or args.episodes < 1:
        p.error("--steps and --episodes must be >= 1")
    torch.set_num_threads(1)
    result = agreement(
        args.model,
        args.env,
        parse_overrides(args.env_kwargs, "env kwarg"),
        args.episodes,
        args.seed,
        args.steps,
        args.noise,
    )
    for group, values in result.items():
        v = np.asarray(values)
        print(
            f"{group}: {len(v)} episodes, mean cosine {v.mean() if len(v) else float('nan'):.3f}, "
            f"below 0.5 in {(v < 0.5).mean() if len(v) else float('nan'):.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
