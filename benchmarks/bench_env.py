"""Env steps per second with random actions, against FetchPickAndPlace-v4 and raw physics.

For each number of blocks N, in one process and interleaved over repeats:

* ``env``: ``FetchBlockConstructionEnv.step`` with random actions (the unwrapped env, no
  Gymnasium wrappers, after one reset);
* ``physics``: the time spent inside the step's ``mujoco.mj_step(model, data, nstep=20)``
  call, timed in the same steps (the physics limit of one env step: 20 substeps);
* ``overhead``: env time minus physics time per step (Python work: action, observation,
  reward), measured on the very same steps, so the difference is not noise between runs;
* ``FetchPickAndPlace-v4`` measured the same way, where it builds (mujoco < 3.12).

Prints a markdown table (medians over repeats).  Use one thread and an idle machine::

    OMP_NUM_THREADS=1 python benchmarks/bench_env.py
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

import gymnasium as gym
import mujoco
import numpy as np

import sb3_blocks  # noqa: F401
from sb3_blocks.envs import FetchBlockConstructionEnv


def time_steps(env: Any, physics_method: str, actions: np.ndarray) -> Tuple[float, float]:
    """(seconds per env step, seconds per step inside the physics call) over ``actions``."""
    original = getattr(env, physics_method)
    spent = [0.0]

    def timed(*args: Any) -> Any:
        start = time.perf_counter()
        result = original(*args)
        spent[0] += time.perf_counter() - start
        return result

    setattr(env, physics_method, timed)
    try:
        start = time.perf_counter()
        for action in actions:
            env.step(action)
        total = time.perf_counter() - start
    finally:
        delattr(env, physics_method)  # back to the class's method
    return total / len(actions), spent[0] / len(actions)


def pick_and_place() -> Optional[Any]:
    try:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        env = gym.make("FetchPickAndPlace-v4").unwrapped
        env.reset(seed=0)
        env.step(env.action_space.sample())
        return env
    except Exception as error:  # it fails on mujoco >= 3.12 (see spec/environment.md)
        name = type(error).__name__
        print(f"FetchPickAndPlace-v4 unavailable on mujoco {mujoco.__version__}: {name}", file=sys.stderr)
        return None


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n-blocks", type=int, nargs="+", default=[1, 2, 4, 6, 8], help="block counts")
    parser.add_argument("--steps", type=int, default=500, help="steps per measurement")
    parser.add_argument("--repeats", type=int, default=9, help="interleaved repeats (median reported)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    actions = rng.uniform(-1, 1, size=(args.steps, 4)).astype(np.float32)
    envs: Dict[str, Tuple[Any, str]] = {}
    for n in args.n_blocks:
        env = FetchBlockConstructionEnv(n_blocks=n, reward_type="Incremental", case="Singletower")
        envs[f"N={n}"] = (env, "_simulate")
    reference = pick_and_place()
    if reference is not None:
        envs["FetchPickAndPlace-v4"] = (reference, "_mujoco_step")
    results: Dict[str, Dict[str, List[float]]] = {name: {"env": [], "physics": []} for name in envs}
    for _ in range(args.repeats):
        for name, (env, physics_method) in envs.items():
            env.reset(seed=args.seed)
            total, physics = time_steps(env, physics_method, actions)
            results[name]["env"].append(total)
            results[name]["physics"].append(physics)

    print(
        f"# bench_env: {datetime.date.today()}, {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}, mujoco {mujoco.__version__}, numpy {np.__version__}, "
        f"{args.steps} steps x {args.repeats} repeats (median)\n"
    )
    ref = None if reference is None else statistics.median(results["FetchPickAndPlace-v4"]["env"])
    print("| env | steps/s | physics steps/s (mj_step x 20) | overhead us/step | steps/s vs FetchPickAndPlace-v4 |")
    print("|---|---|---|---|---|")
    for name in envs:
        env_s = statistics.median(results[name]["env"])
        phys_s = statistics.median(results[name]["physics"])
        over_s = statistics.median(e - p for e, p in zip(results[name]["env"], results[name]["physics"]))
        ratio = "n/a" if ref is None else f"{ref / env_s:.2f}x"
        print(f"| {name} | {1 / env_s:,.0f} | {1 / phys_s:,.0f} | {over_s * 1e6:.0f} | {ratio} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
