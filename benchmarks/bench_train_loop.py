"""Environment steps per second of the whole SAC + HER training loop: this package's
training setup against SB3's MLP SAC + HER on the same env and budget, in one process.

For each number of blocks ``N`` (the curriculum's single-tower stack False stage of that
size) the script builds, from ``hyperparams/sac.yml``'s entry for the env (the settings
``python -m sb3_blocks.train`` uses: batch 256, one gradient step per env step, HER
"future" with 4 relabelled goals, the start distribution of ``env_kwargs``):

* ``graph``: :class:`~sb3_blocks.models.GraphSAC` with the shipped ``GraphPolicy`` settings
  (what the CLI trains);
* ``graph-sb3``: the same policy under SB3's plain ``SAC`` (SB3's ``SAC.train``);
* ``mlp``: SB3's ``SAC`` with ``MultiInputPolicy`` ``net_arch=[256, 256, 256]``, the rest of
  the entry unchanged: the baseline.

Each model first collects ``learning_starts`` random steps and then learns ``--warmup`` env
steps (both untimed: the first gradient steps and policy calls of a process pay one-time
costs, numba's compilation of the attention kernels among them, ~10 s, which would otherwise
land in the first variant's first timing), then learns ``--steps`` env steps (each with its
gradient step) per timing; the variants are timed in
turns, ``--repeats`` times, and the median is reported with the rate against ``mlp``
(``variant steps/s / mlp steps/s``).  No evaluation and no checkpoints (the CLI adds an
evaluation of 100 episodes every 10k steps, ~5% at N = 2, BENCHMARKS.md).

Example (the BENCHMARKS.md table; a smoke run: ``--n-blocks 1 --steps 60 --repeats 1``)::

    OMP_NUM_THREADS=1 python benchmarks/bench_train_loop.py --n-blocks 2,3 --steps 1000 --repeats 3
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from typing import Any, Dict, List, Sequence

import gymnasium as gym
import torch
from bench_policy import print_table  # this folder is on sys.path when a script here runs
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.models import GraphSAC
from sb3_blocks.resources import hyperparams_dir
from sb3_blocks.training.config import load_file, resolve, select_entry

VARIANTS = ("graph", "graph-sb3", "mlp")


def _ints(text: str) -> List[int]:
    return [int(v) for v in text.split(",") if v]


def env_id(n_blocks: int) -> str:
    return (
        f"FetchBlockConstruction_{n_blocks}Blocks_IncrementalReward_DictstateObs_42Rendersize_"
        "FalseStackonly_SingletowerCase-v1"
    )


def make_model(name: str, n_blocks: int, seed: int, warmup: int = 0) -> BaseAlgorithm:
    """The variant's model on the ``n_blocks`` env, with ``hyperparams/sac.yml``'s entry, after
    its ``learning_starts`` random steps and ``warmup`` learning steps (all untimed)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
    ident = env_id(n_blocks)
    entry = select_entry(load_file(str(hyperparams_dir() / "sac.yml")), ident)
    entry = copy.deepcopy(entry)
    env_kwargs = entry.pop("env_kwargs", {})
    entry.pop("n_timesteps", None)
    algo = GraphSAC if name == "graph" else SAC
    if name == "mlp":
        entry["policy"] = "MultiInputPolicy"
        entry["policy_kwargs"] = "dict(net_arch=[256, 256, 256])"
    kwargs: Dict[str, Any] = resolve(entry, algo)
    policy = kwargs.pop("policy")
    env = gym.make(ident, **env_kwargs)
    model = algo(policy, env, seed=seed, device="cpu", **kwargs)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(model.learning_starts, reset_num_timesteps=False)  # the random warm-up, untimed
    if warmup > 0:  # one-time costs (kernel compilation, first allocations) out of the timings
        model.learn(warmup, reset_num_timesteps=False)
    return model


def time_learn(model: BaseAlgorithm, steps: int) -> float:
    """Env steps per second of ``model.learn(steps)`` (one gradient step per env step)."""
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-blocks", type=_ints, default=[2, 3], help="comma-separated N")
    parser.add_argument("--steps", type=int, default=1000, help="env steps per timing")
    parser.add_argument("--repeats", type=int, default=3, help="timings per variant (median reported)")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, from {', '.join(VARIANTS)}")
    parser.add_argument(
        "--warmup", type=int, default=50, help="untimed learning steps per variant before the timings (0: none)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    variants = [v for v in args.variants.split(",") if v]
    rows = []
    for n_blocks in args.n_blocks:
        models = {name: make_model(name, n_blocks, args.seed, args.warmup) for name in variants}
        rates: Dict[str, List[float]] = {name: [] for name in variants}
        for _ in range(args.repeats):
            for name, model in models.items():
                rates[name].append(time_learn(model, args.steps))
        median = {name: statistics.median(values) for name, values in rates.items()}
        rows.append((n_blocks, median))
        print(f"N={n_blocks}: " + ", ".join(f"{k} {v:.1f} steps/s" for k, v in median.items()), flush=True)

    print(
        f"\ntorch {torch.__version__}, {torch.get_num_threads()} thread(s); env steps per second of learn() "
        f"(median of {args.repeats} x {args.steps} steps, variants in turns, after learning_starts and "
        f"{args.warmup} untimed steps); "
        "rate = variant / mlp\n"
    )
    others = [v for v in variants if v != "mlp"] if "mlp" in variants else []
    header = ["N"] + [f"{v} steps/s" for v in variants] + [f"{v} rate vs mlp" for v in others]
    print_table(
        header,
        (
            [str(n_blocks)]
            + [f"{median[v]:.1f}" for v in variants]
            + [f"{median[v] / median['mlp']:.2f}x" for v in others]
            for n_blocks, median in rows
        ),
    )


if __name__ == "__main__":
    main()
