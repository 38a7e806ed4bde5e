"""Time per SAC gradient step: graph policy vs SB3's MultiInputPolicy MLP, in one process.

For each number of blocks ``N`` and batch size ``B`` this builds, on the same
``FetchBlockConstructionEnv(n_blocks=N)``, one SAC model per variant, fills a plain
``DictReplayBuffer`` with random transitions (standard-normal observations, uniform actions:
the cost of a step does not depend on the data), and times ``model.train(gradient_steps=K,
batch_size=B)`` (replay sampling included, for every variant alike), the variants in turns
(each repeat times every variant once) so that the machine's slow phases hit all alike.
Variants:

* ``graph``: :class:`~sb3_blocks.models.GraphSACPolicy` with its defaults (dense backend,
  critics fused, fused Adam, the numba kernels where numba is installed), trained by
  :class:`~sb3_blocks.models.GraphSAC`'s gradient step (what ``python -m sb3_blocks.train``
  runs);
* ``mlp``: SB3's ``SAC`` with ``"MultiInputPolicy"`` and ``net_arch=[256, 256, 256]`` (SB3's
  defaults: per-tensor Adam, SB3's ``SAC.train``): the baseline;
* optional: ``graph-sb3`` (the graph policy under SB3's own ``SAC.train``, i.e. ``graph``
  before the leaner step), ``mlp-fast`` (the MLP under GraphSAC's step), ``graph-torch``
  (the GATv2 rounds in PyTorch ops instead of the numba kernels),
  ``graph-unfused`` (``fuse_critics=False``), ``graph-pyg`` (torch-geometric layers),
  ``graph-compile`` (``compile_networks=True``; compilation happens during the warm-up),
  ``graph-norm`` (``normalize_input=True``), ``graph-adam`` (``fused=False``: PyTorch's
  per-tensor Adam), ``mlp-fused`` (the MLP with fused Adam), ``graph-yml``
  (``hyperparams/sac.yml``'s network: input normalisation and residual rounds) and
  ``graph-yml128`` / ``graph-yml256`` (the same with ``net_arch`` ``[128] * 3`` /
  ``[256] * 3`` instead of ``[64] * 3``), ``graph-gnn128`` (``sac.yml``'s network with a
  graph network of ``embed_dim`` 128 instead of 64, the MLP heads ``[64] * 3``).  Every ``graph*`` variant but
  ``graph-sb3`` runs GraphSAC's step.

It prints a markdown table (ms per gradient step, and each variant's rate relative to the
MLP: ``mlp ms / variant ms``, so > 1 means faster than the MLP) and the latency of one
``policy.predict`` on a single observation (the acting cost).  ``--graph-build`` adds, for
each graph variant, the time of the five node-graph builds a step makes (one per pass)
against the step: what building the graph once per batch could save at most.

Example (the full table; a smoke run: ``--n-blocks 2 --batch 32 --steps 3``)::

    OMP_NUM_THREADS=1 python benchmarks/bench_policy.py --n-blocks 1,2,3,4,6 --batch 256,2048
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Dict, Iterable, List, Sequence

import numpy as np
import torch
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.preprocessing import preprocess_obs

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import GraphSAC, GraphSACPolicy
from sb3_blocks.models.kernels import NUMBA_AVAILABLE, use_attention_kernel

VARIANTS = (
    "graph",
    "mlp",
    "graph-sb3",
    "mlp-fast",
    "graph-torch",
    "graph-unfused",
    "graph-pyg",
    "graph-compile",
    "graph-norm",
    "graph-adam",
    "mlp-fused",
    "graph-yml",
    "graph-yml128",
    "graph-yml256",
    "graph-gnn128",
)


def _ints(text: str) -> List[int]:
    return [int(v) for v in text.split(",") if v]


def _variant_args(name: str) -> Dict:
    if name in ("mlp", "mlp-fused", "mlp-fast"):
        kwargs = dict(net_arch=[256, 256, 256])
        if name == "mlp-fused":
            kwargs["optimizer_kwargs"] = dict(fused=True)
        return dict(policy="MultiInputPolicy", policy_kwargs=kwargs)
    kwargs: Dict = {}
    if name == "graph-unfused":
        kwargs = dict(fuse_critics=False)
    elif name == "graph-pyg":
        kwargs = dict(features_extractor_kwargs=dict(backend="pyg"))
    elif name == "graph-compile":
        kwargs = dict(compile_networks=True)
    elif name == "graph-norm":  # input normalisation alone
        kwargs = dict(features_extractor_kwargs=dict(normalize_input=True))
    elif name == "graph-adam":  # PyTorch's per-tensor CPU Adam instead of the policy's fused default
        kwargs = dict(optimizer_kwargs=dict(fused=False))
    elif name in ("graph-yml", "graph-yml128", "graph-yml256"):  # sac.yml's network; wider MLP heads
        width = int(name[len("graph-yml") :] or 64)
        kwargs = dict(net_arch=[width] * 3, features_extractor_kwargs=dict(normalize_input=True, residual=True))
    elif name == "graph-gnn128":  # sac.yml's network with a wider graph network
        kwargs = dict(
            net_arch=[64] * 3, features_extractor_kwargs=dict(normalize_input=True, residual=True, embed_dim=128)
        )
    elif name not in ("graph", "graph-torch", "graph-sb3"):  # graph-torch: the same policy, another kernel (_kernel)
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
    return dict(policy=GraphSACPolicy, policy_kwargs=kwargs)


def _kernel(name: str) -> str:
    """The attention kernel a variant runs with (:func:`sb3_blocks.models.kernels.set_attention_kernel`)."""
    return "torch" if name == "graph-torch" else "auto"


def make_model(name: str, n_blocks: int, buffer_size: int, device: str, seed: int) -> SAC:
    env = TimeLimit(FetchBlockConstructionEnv(n_blocks=n_blocks), 50 * n_blocks)
    args = _variant_args(name)
    # SB3's SAC.train for the baseline and graph-sb3, GraphSAC's leaner step for the others.
    algo = SAC if name in ("mlp", "mlp-fused", "graph-sb3") else GraphSAC
    model = algo(
        args["policy"],
        env,
        policy_kwargs=args["policy_kwargs"],
        buffer_size=buffer_size,
        learning_starts=0,
        device=device,
        seed=seed,
    )
    return fill_random(model, buffer_size, seed)


def fill_random(model: SAC, buffer_size: int, seed: int) -> SAC:
    """Silence ``model``'s logger and fill its replay buffer with ``buffer_size`` random
    transitions (the cost of a gradient step does not depend on the data)."""
    model.set_logger(Logger(folder=None, output_formats=[]))
    rng = np.random.default_rng(seed)
    spaces = model.observation_space.spaces
    for _ in range(buffer_size):
        obs = {key: rng.standard_normal((1, *space.shape)) for key, space in spaces.items()}
        nxt = {key: rng.standard_normal((1, *space.shape)) for key, space in spaces.items()}
        model.replay_buffer.add(obs, nxt, rng.uniform(-1, 1, (1, 4)), rng.standard_normal(1), np.zeros(1), [{}])
    return model


def time_train(model: SAC, batch: int, steps: int, warmup: int, repeats: int) -> float:
    """Median milliseconds per gradient step of ``repeats`` timings of ``steps`` steps."""
    model.train(gradient_steps=warmup, batch_size=batch)
    return statistics.median(time_steps(model, batch, steps) for _ in range(repeats))


def time_steps(model: SAC, batch: int, steps: int) -> float:
    """Milliseconds per gradient step of one timing of ``steps`` steps."""
    if model.device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    model.train(gradient_steps=steps, batch_size=batch)
    if model.device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - start) / steps * 1e3


def time_interleaved(models: Dict[str, SAC], batch: int, steps: int, warmup: int, repeats: int) -> Dict[str, float]:
    """Median milliseconds per gradient step of every model, timed in turns (repeat ``r`` of
    every variant before repeat ``r + 1`` of any), so that a slow phase of a noisy machine
    falls on all variants alike."""
    for name, model in models.items():
        with use_attention_kernel(_kernel(name)):
            model.train(gradient_steps=warmup, batch_size=batch)
    times: Dict[str, List[float]] = {name: [] for name in models}
    for _ in range(repeats):
        for name, model in models.items():
            with use_attention_kernel(_kernel(name)):
                times[name].append(time_steps(model, batch, steps))
    return {name: statistics.median(values) for name, values in times.items()}


def count_flops(model: SAC, batch: int) -> float:
    """GFLOP of one gradient step as torch counts them (matrix products: mm, bmm, addmm, ...;
    elementwise work is not counted), after one untimed step."""
    from torch.utils.flop_counter import FlopCounterMode

    model.train(gradient_steps=1, batch_size=batch)
    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=1, batch_size=batch)
    return counter.get_total_flops() / 1e9


def time_graph_builds(model: SAC, batch: int, steps: int, repeats: int) -> Dict[str, float]:
    """Median milliseconds of the five node-graph builds (:class:`~sb3_blocks.models.graph.BlockGraph`)
    of one GraphSAC step, and of the step itself, timed in turns on a graph variant.

    A step builds the graph five times, as its passes do: the actor and the target critics on
    ``next_obs`` (no grad), the critics, the actor and the critics again on ``obs``.  The
    builds are timed on one sampled batch, in training mode (the input normaliser, where on,
    updates its statistics as it does in the step).  One shared build per batch would save
    at most the difference between five builds and one."""
    policy = model.policy
    data = model.replay_buffer.sample(batch)
    obs, next_obs, actions = data.observations, data.next_observations, data.actions
    actor_graph, critic_graph, target_graph = (
        policy.actor.features_extractor.graph,
        policy.critic.graph,
        policy.critic_target.graph,
    )

    def builds() -> None:
        with torch.no_grad():
            actor_graph(preprocess_obs(next_obs, policy.observation_space))
            target_graph(preprocess_obs(next_obs, policy.observation_space), actions)
        critic_graph(preprocess_obs(obs, policy.observation_space), actions)
        actor_graph(preprocess_obs(obs, policy.observation_space))
        critic_graph(preprocess_obs(obs, policy.observation_space), actions)

    policy.set_training_mode(True)
    build_ms, step_ms = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            builds()
        build_ms.append((time.perf_counter() - start) / steps * 1e3)
        step_ms.append(time_steps(model, batch, steps))
    return {"builds": statistics.median(build_ms), "step": statistics.median(step_ms)}


def time_predict(model: SAC, n_blocks: int, calls: int) -> float:
    """Median milliseconds of one deterministic ``predict`` on a single observation."""
    env = FetchBlockConstructionEnv(n_blocks=n_blocks)
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        model.predict(obs, deterministic=True)
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        model.predict(obs, deterministic=True)
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def print_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> None:
    """Print a markdown table: ``header`` and one line per row of cells."""
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for cells in rows:
        print("| " + " | ".join(cells) + " |")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-blocks", type=_ints, default=[1, 2, 3, 4, 6], help="comma-separated N")
    parser.add_argument("--batch", type=_ints, default=[256, 2048], help="comma-separated batch sizes")
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per timing")
    parser.add_argument("--warmup", type=int, default=3, help="untimed gradient steps first")
    parser.add_argument("--repeats", type=int, default=3, help="timings per cell (median reported)")
    parser.add_argument("--predict-calls", type=int, default=200, help="single-observation predicts timed")
    parser.add_argument("--variants", default="graph,mlp", help=f"comma-separated, from {', '.join(VARIANTS)}")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--flops", action="store_true", help="also count each variant's matmul GFLOP per gradient step")
    parser.add_argument(
        "--graph-build",
        action="store_true",
        help="also time, for each graph variant, the five node-graph builds of a step against the step",
    )
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    variants = [v for v in args.variants.split(",") if v]
    for name in variants:
        _variant_args(name)  # fail early on a typo
    buffer_size = max(args.batch)
    rows, latency, flops, graph_builds = [], [], [], []
    for n_blocks in args.n_blocks:
        models = {name: make_model(name, n_blocks, buffer_size, args.device, args.seed) for name in variants}
        for batch in args.batch:
            ms = time_interleaved(models, batch, args.steps, args.warmup, args.repeats)
            rows.append((n_blocks, batch, ms))
            print(f"N={n_blocks} B={batch}: " + ", ".join(f"{k} {v:.2f} ms" for k, v in ms.items()), flush=True)
        latency.append((n_blocks, {}))
        for name in variants:
            with use_attention_kernel(_kernel(name)):
                latency[-1][1][name] = time_predict(models[name], n_blocks, args.predict_calls)
        if args.graph_build:
            for name in variants:
                if name.startswith("graph") and name != "graph-pyg":  # graph-pyg builds edge lists instead
                    for batch in args.batch:
                        with use_attention_kernel(_kernel(name)):
                            timed = time_graph_builds(models[name], batch, args.steps, args.repeats)
                        graph_builds.append((n_blocks, batch, name, timed))
        if args.flops:
            flops.append((n_blocks, {}))
            for name in variants:
                with use_attention_kernel(_kernel(name)):
                    flops[-1][1][name] = count_flops(models[name], args.batch[0])

    print(
        f"\ntorch {torch.__version__}, {torch.get_num_threads()} thread(s), device {args.device}, "
        f"numba kernel {'available' if NUMBA_AVAILABLE else 'not installed'}; "
        f"ms per SAC gradient step (median of {args.repeats} x {args.steps} steps, variants timed in turns, "
        "replay sampling "
        "included, plain replay buffer of random transitions); rate = mlp ms / variant ms\n"
    )
    others = [v for v in variants if v != "mlp"] if "mlp" in variants else []
    header = ["N", "batch"] + [f"{v} ms/step" for v in variants] + [f"{v} rate vs mlp" for v in others]
    print_table(
        header,
        (
            [str(n_blocks), str(batch)]
            + [f"{ms[v]:.2f}" for v in variants]
            + [f"{ms['mlp'] / ms[v]:.2f}x" for v in others]
            for n_blocks, batch, ms in rows
        ),
    )
    print("\nForward latency, one observation (`model.predict(obs, deterministic=True)`, median ms)\n")
    print("| N | " + " | ".join(variants) + " |")
    print("|" + "---|" * (len(variants) + 1))
    for n_blocks, ms in latency:
        print(f"| {n_blocks} | " + " | ".join(f"{ms[v]:.3f}" for v in variants) + " |")
    if graph_builds:
        print("\nNode-graph builds (`BlockGraph`) per gradient step: five, one per pass (median ms, timed in turns)\n")
        print_table(
            ["N", "batch", "variant", "5 builds ms", "step ms", "share of the step", "saved by one build, at most"],
            (
                [str(n), str(b), name, f"{t['builds']:.3f}", f"{t['step']:.2f}", f"{t['builds'] / t['step']:.1%}"]
                + [f"{0.8 * t['builds'] / t['step']:.1%}"]
                for n, b, name, t in graph_builds
            ),
        )
    if flops:
        print(f"\nMatmul GFLOP per gradient step at batch {args.batch[0]} (torch's FlopCounterMode)\n")
        print("| N | " + " | ".join(variants) + " |")
        print("|" + "---|" * (len(variants) + 1))
        for n_blocks, gflop in flops:
            print(f"| {n_blocks} | " + " | ".join(f"{gflop[v]:.3f}" for v in variants) + " |")


if __name__ == "__main__":
    main()
