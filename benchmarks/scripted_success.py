"""How often the pick-and-place script builds the construction, and how fast.

The script (:class:`sb3_blocks.envs.scripted.PickAndPlaceScript`) is what
:class:`sb3_blocks.envs.wrappers.ScriptedTakeover` lets finish stalled training episodes, so
its own success bounds what those episodes can show.  For each case this runs ``--episodes``
episodes (reset seeds ``--seed``, ``--seed + 1``, ...) of the script alone, to the env's time
limit, and prints the share solved at the last step and the median step of the first success::

    python benchmarks/scripted_success.py --episodes 50 [--noise 0.1] [--funnel]

``--funnel`` runs the script's teaching version (``PickAndPlaceScript(funnel=True)``).

Cases: towers of 1 (stack False: half the goals in the air) to 4 blocks from the standard
start, a 3-block stack-False goal, and two partial 3-block starts (gripper above the placed
blocks; holding the top placed one).
"""

from __future__ import annotations

import argparse
from typing import Any, Dict, List, Tuple

import gymnasium as gym
import numpy as np

import sb3_blocks  # noqa: F401  (registers the envs)
from sb3_blocks.envs.scripted import PickAndPlaceScript


def env_id(n_blocks: int, stack: bool) -> str:
    return (
        f"FetchBlockConstruction_{n_blocks}Blocks_IncrementalReward_DictstateObs_42Rendersize_"
        f"{stack}Stackonly_SingletowerCase-v1"
    )


CASES: List[Tuple[str, int, bool, Dict[str, Any]]] = [
    ("1 block, stack False", 1, False, {}),
    ("2-block tower", 2, True, {}),
    ("3-block tower", 3, True, {}),
    ("4-block tower", 4, True, {}),
    ("3 blocks, stack False", 3, False, {}),
    ("3-block tower, gripper above placed blocks", 3, True, {"p_start_at_goal": 1.0, "p_start_above_tower": 1.0}),
    ("3-block tower, holding the top placed block", 3, True, {"p_start_at_goal": 1.0, "p_start_holding_top": 1.0}),
]


def run_case(
    n_blocks: int, stack: bool, kwargs: Dict[str, Any], episodes: int, seed: int, noise: float, funnel: bool = False
) -> Tuple:
    env = gym.make(env_id(n_blocks, stack), **kwargs)
    script = PickAndPlaceScript(noise=noise, seed=seed, table_height=env.unwrapped.height_offset, funnel=funnel)
    solved, first = [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done, step, first_success = False, 0, None
        while not done:
            obs, _, terminated, truncated, info = env.step(script(obs))
            step += 1
            done = terminated or truncated
            if first_success is None and info["is_success"]:
                first_success = step
        solved.append(info["is_success"])
        if first_success is not None:
            first.append(first_success)
    return float(np.mean(solved)), (float(np.median(first)) if first else float("nan")), 50 * n_blocks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=0.0, help="std of the motion noise (0.1 in P2V3GMXT)")
    parser.add_argument("--funnel", action="store_true", help="the script's teaching version (funnel=True)")
    args = parser.parse_args()
    print(f"{args.episodes} episodes per case, reset seeds {args.seed}..., noise {args.noise}, funnel {args.funnel}")
    print("| case | solved | median first-success step | time limit |\n|---|---|---|---|")
    for name, n_blocks, stack, kwargs in CASES:
        rate, median, limit = run_case(n_blocks, stack, kwargs, args.episodes, args.seed, args.noise, args.funnel)
        print(f"| {name} | {rate:.2f} | {median:.0f} | {limit} |")


if __name__ == "__main__":
    main()
