"""Time one GATv2 round, forward and backward, with and without the numba kernels.

A round is what :class:`~sb3_blocks.models.DenseGraphNetwork` runs ``n_rounds`` times:
``DenseGATv2Conv`` (Table 2 sizes: 64 channels in and out, 4 heads of 16), then LayerNorm,
then LeakyReLU, on ``K`` ensemble members (1: the actor, 2: the fused critics), a batch of
``B`` samples of ``N`` nodes with every node real.  Variants, timed in turns (repeat ``r`` of
every variant before repeat ``r + 1`` of any):

* ``torch``: everything in PyTorch ops (``use_attention_kernel("torch")``);
* ``kernel``: the numba attention kernel, the LayerNorm and LeakyReLU in PyTorch ops;
* ``fused``: the numba kernel with the LayerNorm and LeakyReLU in it (the default path).

It prints ms per round (forward + backward of ``(out * target).sum()``) and the speed-ups
against ``torch``.  Example::

    OMP_NUM_THREADS=1 python benchmarks/bench_kernels.py --n-blocks 2,3,4,6 --batch 256,2048 --ensemble 1,2
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Callable, Dict, List, Sequence

import torch
from torch import nn

from sb3_blocks.models import DenseGATv2Conv, EnsembleLayerNorm
from sb3_blocks.models.kernels import NUMBA_AVAILABLE, use_attention_kernel

VARIANTS = ("torch", "kernel", "fused")


def _ints(text: str) -> List[int]:
    return [int(v) for v in text.split(",") if v]


def make_round(k: int, batch: int, n: int, seed: int) -> Dict[str, Callable[[], None]]:
    """One forward + backward pass of a round per variant, on shared layers and data."""
    torch.manual_seed(seed)
    conv, norm, act = DenseGATv2Conv(64, 16, heads=4, n_ensemble=k), EnsembleLayerNorm(64, k), nn.LeakyReLU()
    x = torch.randn(k, batch, n, 64, requires_grad=True)
    target = torch.randn(k, batch, n, 64)

    def torch_round() -> None:
        with use_attention_kernel("torch"):
            (act(norm(conv(x))) * target).sum().backward()

    def kernel_round() -> None:
        (act(norm(conv(x))) * target).sum().backward()

    def fused_round() -> None:
        (conv(x, norm=norm, activation=act) * target).sum().backward()

    return {"torch": torch_round, "kernel": kernel_round, "fused": fused_round}


def time_variants(rounds: Dict[str, Callable[[], None]], calls: int, warmup: int, repeats: int) -> Dict[str, float]:
    """Median ms per call of each variant, timed in turns."""
    for run in rounds.values():
        for _ in range(warmup):
            run()
    times: Dict[str, List[float]] = {name: [] for name in rounds}
    for _ in range(repeats):
        for name, run in rounds.items():
            start = time.perf_counter()
            for _ in range(calls):
                run()
            times[name].append((time.perf_counter() - start) / calls * 1e3)
    return {name: statistics.median(values) for name, values in times.items()}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-blocks", type=_ints, default=[2, 3, 4, 6], help="comma-separated N")
    parser.add_argument("--batch", type=_ints, default=[256, 2048], help="comma-separated batch sizes")
    parser.add_argument("--ensemble", type=_ints, default=[1, 2], help="comma-separated K (1 actor, 2 critics)")
    parser.add_argument("--calls", type=int, default=20, help="rounds per timing")
    parser.add_argument("--warmup", type=int, default=3, help="untimed rounds per variant first")
    parser.add_argument("--repeats", type=int, default=5, help="timings per cell (median reported)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not NUMBA_AVAILABLE:
        parser.error('numba is not installed: pip install "sb3-blocks[fast]"')

    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); ms per GATv2 round, forward + backward "
        f"(median of {args.repeats} x {args.calls} rounds, variants in turns)\n"
    )
    print("| K | N | batch | torch ms | kernel ms | fused ms | kernel speed-up | fused speed-up |")
    print("|---|---|---|---|---|---|---|---|")
    for k in args.ensemble:
        for n in args.n_blocks:
            for batch in args.batch:
                ms = time_variants(make_round(k, batch, n, args.seed), args.calls, args.warmup, args.repeats)
                print(
                    f"| {k} | {n} | {batch} | {ms['torch']:.3f} | {ms['kernel']:.3f} | {ms['fused']:.3f} | "
                    f"{ms['torch'] / ms['kernel']:.2f}x | {ms['torch'] / ms['fused']:.2f}x |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
