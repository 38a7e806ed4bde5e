"""What the moving average of the weights (the curriculum's ``ema_horizon``) costs the
training loop: env steps per second of the shipped training setup with and without
:class:`~sb3_blocks.training.ema.PolicyEMA` updated at every env step, in one process.

The model is ``bench_train_loop.py``'s ``graph`` variant (:class:`~sb3_blocks.models.GraphSAC`
with ``hyperparams/sac.yml``'s entry for the ``N``-block stack-False env: batch 256, one
gradient step per env step).  It first collects ``learning_starts`` random steps and learns
``--warmup`` env steps (untimed: a process's first gradient steps pay one-time costs such as
the attention kernels' compilation, which would otherwise land in ``plain``'s first timing);
then ``plain`` (``learn(steps)``) and ``ema`` (the same with a callback that folds the
weights into the average after every env step, as :class:`~sb3_blocks.training.curriculum.CurriculumCallback`
does) are timed in turns, ``--repeats`` times, on the same model (the average changes
nothing that is trained).  Reported: the median steps/s of each and ``ema / plain``; and the
time of one :meth:`~sb3_blocks.training.ema.PolicyEMA.update` and one swap in and out
(:meth:`~sb3_blocks.training.ema.PolicyEMA.swapped_in`, done once per evaluation).

Example (the BENCHMARKS.md figures; a smoke run: ``--n-blocks 1 --steps 40 --repeats 1``)::

    OMP_NUM_THREADS=1 python benchmarks/bench_ema.py --n-blocks 3 --steps 500 --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Dict, List

import torch
from bench_train_loop import make_model  # this folder is on sys.path when a script here runs
from stable_baselines3.common.callbacks import BaseCallback

from sb3_blocks.training.ema import PolicyEMA


class _Update(BaseCallback):
    """Folds the weights into ``ema`` after every env step."""

    def __init__(self, ema: PolicyEMA) -> None:
        super().__init__()
        self.ema = ema

    def _on_step(self) -> bool:
        self.ema.update(self.model.n_envs)
        return True


def _per_call_ms(function, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        function()
    return (time.perf_counter() - start) / calls * 1e3


def main(argv: List[str] | None = None) -> Dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-blocks", type=int, default=3, help="blocks of the env (default: 3)")
    parser.add_argument("--steps", type=int, default=500, help="env steps per timing (default: 500)")
    parser.add_argument("--repeats", type=int, default=3, help="timings of each variant, in turns (default: 3)")
    parser.add_argument("--horizon", type=float, default=15_000, help="ema_horizon, env steps (default: 15000)")
    parser.add_argument("--warmup", type=int, default=50, help="untimed learning steps first (default: 50)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    model = make_model("graph", args.n_blocks, args.seed, args.warmup)
    ema = PolicyEMA(model.policy, args.horizon)
    rates: Dict[str, List[float]] = {"plain": [], "ema": []}
    for _ in range(args.repeats):
        for name in ("plain", "ema"):
            callback = _Update(ema) if name == "ema" else None
            start = time.perf_counter()
            model.learn(args.steps, callback=callback, reset_num_timesteps=False)
            rates[name].append(args.steps / (time.perf_counter() - start))

    def swap() -> None:
        with ema.swapped_in():
            pass

    result = {
        "plain_steps_per_s": statistics.median(rates["plain"]),
        "ema_steps_per_s": statistics.median(rates["ema"]),
        "update_ms": _per_call_ms(ema.update, 500),
        "swap_ms": _per_call_ms(swap, 100),
        "tensors": float(len(ema.names)),
        "parameters": float(sum(tensor.numel() for tensor in ema.average.values())),
    }
    result["ema_over_plain"] = result["ema_steps_per_s"] / result["plain_steps_per_s"]
    print(f"N = {args.n_blocks}, torch threads {torch.get_num_threads()}, {args.steps} steps x {args.repeats}")
    print(f"plain {result['plain_steps_per_s']:.1f} steps/s  (each: {', '.join(f'{r:.1f}' for r in rates['plain'])})")
    print(f"ema   {result['ema_steps_per_s']:.1f} steps/s  (each: {', '.join(f'{r:.1f}' for r in rates['ema'])})")
    print(f"ema / plain {result['ema_over_plain']:.3f}")
    print(
        f"one update {result['update_ms']:.3f} ms, one swap in and out {result['swap_ms']:.3f} ms "
        f"({int(result['tensors'])} tensors, {int(result['parameters'])} numbers)"
    )
    return result


if __name__ == "__main__":
    main()
