"""Ablation of the relational core: GATv2 vs DeepSet, self-attention, graph network and MLP.

Every variant is :class:`~sb3_blocks.models.GraphSACPolicy` with the same nodes, the same
decoder and the same defaults (embedding 64, 3 rounds, 4 heads where there are heads,
LayerNorm, attention pooling), selected by ``features_extractor_kwargs=dict(network=NAME)``
for the actor and the critics (the action in every critic node):
``gatv2`` (default), ``deepset``, ``mhsa``, ``graph_network``, ``mlp`` (flat baseline for a
fixed ``N``).

Two modes:

* **timing** (default): ms per SAC gradient step (``model.train``, replay sampling included)
  at ``N = 1, 3, 6`` blocks, batch 256, one torch thread, on a plain ``DictReplayBuffer``
  filled with random transitions (the cost of a step does not depend on the data), with
  SB3's ``MultiInputPolicy`` MLP ``[256, 256, 256]`` timed in the same process as the
  baseline (``rate = sb3-mlp ms / variant ms``, > 1 means faster than it).
* **learning** (``--learning``): each network trained on the first curriculum stage
  (1 block, stack False, Block1Only reward, as in ``hyperparams/curriculum/paper.yml``) for a
  fixed env-step budget on several seeds, through
  :mod:`sb3_blocks.training.trainer` with ``hyperparams/sac.yml``'s entry and the network
  set as the train CLI's ``--network`` does (its other ``policy_kwargs`` kept); one run folder per
  (network, seed) under ``--log-folder``, a learning-curve PNG per network
  (:func:`~sb3_blocks.evaluation.media.plot_runs`, mean and min-max over seeds), one PNG of
  all networks' evaluation success rates against env steps, and a markdown table.  Runs go
  seed by seed (every network on seed 0 first) and checkpoint every ``--save-freq`` steps;
  started again with the same arguments, the benchmark skips the finished runs and continues
  the interrupted one from its latest checkpoint, so it can be spread over several sessions
  (``--report-only`` tabulates what is finished without training).  ``--export DIR`` copies
  the few small files of each finished run that the report reads (monitor logs, stage
  history, config) into ``DIR/<network>/seed_<S>/``, marked finished, so that the report
  can be made again from ``DIR`` (``--report-only -f DIR``) when the run folders, with
  their models, checkpoints and replay buffers, are gone.  Several processes
  may share one ``--log-folder`` (e.g. one per core, ``--seeds 0`` and ``--seeds 1,2``): a
  run being trained by a live process is skipped by the others.

Examples (the full benchmark, then smoke runs)::

    OMP_NUM_THREADS=1 python benchmarks/bench_ablation.py
    OMP_NUM_THREADS=1 python benchmarks/bench_ablation.py --learning --budget 30000 --seeds 0,1,2
    OMP_NUM_THREADS=1 python benchmarks/bench_ablation.py --steps 2 --repeats 1 --n-blocks 1,3
    OMP_NUM_THREADS=1 python benchmarks/bench_ablation.py --learning --budget 300 --seeds 0 --eval-freq 200 \
        --eval-episodes 2 --hyperparams learning_starts:150 batch_size:32 -f /tmp/ablation_smoke
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np
import torch

# Shared with the policy benchmark (this folder is on sys.path when a script here runs).
from bench_policy import fill_random, time_train  # noqa: E402
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import NETWORKS, GraphSACPolicy


def _first_stage() -> str:
    """The env id of the first stage of ``hyperparams/curriculum/paper.yml``."""
    from sb3_blocks.training.curriculum import Curriculum
    from sb3_blocks.training.trainer import DEFAULT_CURRICULUM

    return Curriculum.from_file(str(DEFAULT_CURRICULUM)).stages[0].env


#: The first stage of hyperparams/curriculum/paper.yml (1 block, stack False, Block1Only).
FIRST_STAGE = _first_stage()
#: SB3's MLP policy, the in-process baseline of the timing mode.
SB3_MLP = "sb3-mlp"


def _ints(text: str) -> List[int]:
    return [int(v) for v in text.split(",") if v]


def _networks(text: str) -> List[str]:
    names = [v for v in text.split(",") if v]
    unknown = [n for n in names if n not in NETWORKS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown network(s) {unknown}; valid: {', '.join(NETWORKS)}")
    return names


# ------------------------------------------------------------------------------ timing
def make_model(variant: str, n_blocks: int, buffer_size: int, device: str, seed: int) -> SAC:
    """A SAC model on ``n_blocks`` blocks with a replay buffer of ``buffer_size`` random transitions."""
    env = TimeLimit(FetchBlockConstructionEnv(n_blocks=n_blocks), 50 * n_blocks)
    if variant == SB3_MLP:
        policy: Any = "MultiInputPolicy"
        policy_kwargs: Dict[str, Any] = dict(net_arch=[256, 256, 256])
    else:
        policy, policy_kwargs = GraphSACPolicy, dict(features_extractor_kwargs=dict(network=variant))
    model = SAC(
        policy, env, policy_kwargs=policy_kwargs, buffer_size=buffer_size, learning_starts=0, device=device, seed=seed
    )
    return fill_random(model, buffer_size, seed)


def run_timing(args: argparse.Namespace) -> None:
    variants = list(args.networks) + [SB3_MLP]
    rows = []
    for n_blocks in args.n_blocks:
        ms: Dict[str, float] = {}
        params: Dict[str, int] = {}
        for variant in variants:  # one model at a time: the buffers of all would not matter, the RAM might
            model = make_model(variant, n_blocks, args.batch, args.device, args.seed)
            trained = list(model.policy.actor.parameters()) + list(model.policy.critic.parameters())
            params[variant] = sum(p.numel() for p in trained)
            ms[variant] = time_train(model, args.batch, args.steps, args.warmup, args.repeats)
            del model
        rows.append((n_blocks, ms, params))
        print(f"N={n_blocks} B={args.batch}: " + ", ".join(f"{k} {v:.2f} ms" for k, v in ms.items()), flush=True)

    print(
        f"\ntorch {torch.__version__}, {torch.get_num_threads()} thread(s), device {args.device}; "
        f"ms per SAC gradient step at batch {args.batch} (median of {args.repeats} x {args.steps} steps, replay "
        f"sampling included, plain replay buffer of random transitions); rate = {SB3_MLP} ms / network ms "
        "(> 1: faster than SB3's MultiInputPolicy [256, 256, 256])\n"
    )
    header = ["network"] + [f"N={n} ms/step" for n, _, _ in rows] + [f"N={n} rate" for n, _, _ in rows]
    header.append(f"parameters (N={rows[-1][0]})")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for variant in variants:
        cells = [variant] + [f"{ms[variant]:.2f}" for _, ms, _ in rows]
        cells += [f"{ms[SB3_MLP] / ms[variant]:.2f}x" for _, ms, _ in rows]
        cells.append(f"{rows[-1][2][variant]:,}")
        print("| " + " | ".join(cells) + " |")


# ---------------------------------------------------------------------------- learning
def _summary(run_dirs: Sequence[Path], window: int) -> Dict[str, Any]:
    from sb3_blocks.evaluation.media import load_run_curves

    finals, bests, train_rates, steps_to = [], [], [], []
    for run in run_dirs:
        curves = load_run_curves(str(run))
        if len(curves["eval_success"]):
            finals.append(float(curves["eval_success"][-1]))
            bests.append(float(curves["eval_success"].max()))
            hit = np.nonzero(curves["eval_success"] >= 0.9)[0]
            steps_to.append(float(curves["eval_steps"][hit[0]]) if len(hit) else float("nan"))
        successes = np.nan_to_num(curves["successes"][-window:])
        if len(successes):
            train_rates.append(float(successes.mean()))
    return dict(final=finals, best=bests, train=train_rates, steps_to_90=steps_to)


def _fmt(values: Sequence[float], digits: int = 2) -> str:
    values = [v for v in values if not np.isnan(v)]
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def _plot_all(results: Dict[str, List[Path]], output: Path, budget: int, window: int) -> None:
    """One line (mean over seeds, min-max band) per network against env steps: the
    evaluation success rate (deterministic, standard start) above, the training episodes'
    success rate (stochastic policy, the config's training starts, ``window``-episode
    moving average) below."""
    from sb3_blocks.evaluation.media import _pyplot, _smooth, load_run_curves

    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    grid = np.linspace(0, budget, 200)
    for network, run_dirs in results.items():
        curves = [load_run_curves(str(r)) for r in run_dirs]
        curves = [c for c in curves if len(c["eval_steps"]) and len(c["steps"])]
        if not curves:
            continue
        eval_grid = np.unique(np.concatenate([c["eval_steps"] for c in curves]))
        panels = (
            (axes[0], eval_grid, [np.interp(eval_grid, c["eval_steps"], c["eval_success"]) for c in curves], "o-"),
            (
                axes[1],
                grid,
                [
                    np.interp(grid, c["steps"], _smooth(np.nan_to_num(c["successes"]), window), left=np.nan)
                    for c in curves
                ],
                "-",
            ),
        )
        color = None
        for ax, x, rows, style in panels:
            values = np.stack(rows)
            line = ax.plot(x, values.mean(0), style, ms=3, color=color, label=f"{network} ({len(curves)} seed(s))")[0]
            color = line.get_color()
            if len(curves) > 1:
                ax.fill_between(x, values.min(0), values.max(0), color=color, alpha=0.15)
    axes[0].set_ylabel("evaluation success rate\n(deterministic, standard start)")
    axes[1].set_ylabel(f"training success rate\n({window}-episode moving average)")
    axes[1].set_xlabel("env steps")
    for ax in axes:
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlim(0, budget)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title("first curriculum stage (1 block, stack False): relational core ablation", fontsize=9)
    fig.tight_layout()
    fig.savefig(output, dpi=120)
    plt.close(fig)


#: Marks an exported copy of a finished run (see :func:`export_run`).
FINISHED = "finished.json"


def _finished(run: Path) -> bool:
    return (run / "model.zip").is_file() or (run / FINISHED).is_file()


def _run_folder(root: Path) -> Path | None:
    """The run under ``root`` (``root/sac/<env>_<k>``) to report or continue: a finished one
    (``model.zip``, or an exported copy) first, else the newest with a complete checkpoint;
    ``None`` if neither."""
    from sb3_blocks.training.checkpoint import latest_checkpoint

    runs = sorted((root / "sac").glob("*_*"), key=lambda p: p.stat().st_mtime) if (root / "sac").is_dir() else []
    finished = [r for r in runs if _finished(r)]
    if finished:
        return finished[-1]
    resumable = [r for r in runs if latest_checkpoint(r) is not None]
    return resumable[-1] if resumable else None


def train_one(args: argparse.Namespace, network: str, seed: int, overrides: Dict[str, Any]) -> Path | None:
    """Train (network, seed) to the budget, continuing an interrupted run from its latest
    checkpoint and skipping a finished one, so that the benchmark can run across sessions;
    None when another live process is training it."""

    root = Path(args.log_folder) / network / f"seed_{seed}"
    found = _run_folder(root)
    if found is not None and _finished(found):
        print(f"{network} seed {seed}: finished earlier, {found}", flush=True)
        return found
    owner = _claim(root)
    if owner is not None:
        print(f"{network} seed {seed}: being trained by process {owner}, skipped here", flush=True)
        return None
    try:
        return _train(args, network, seed, overrides, root, found)
    finally:
        (root / LOCK).unlink(missing_ok=True)


#: Marks a (network, seed) folder as being trained, with the pid of the process doing it.
LOCK = ".training.pid"


def _claim(root: Path) -> int | None:
    """Take ``root`` for this process; the pid of a live process that has it, else None
    (several benchmark processes can then share one ``--log-folder``)."""
    root.mkdir(parents=True, exist_ok=True)
    lock = root / LOCK
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            text = lock.read_text().strip()
            pid = int(text) if text.isdigit() else 0
            try:
                if pid > 0:
                    os.kill(pid, 0)
                    return pid
            except ProcessLookupError:
                pass
            except PermissionError:
                return pid
            lock.unlink(missing_ok=True)  # left by a process that died
            continue
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        return None
    raise RuntimeError(f"could not take {lock}")


def _train(
    args: argparse.Namespace, network: str, seed: int, overrides: Dict[str, Any], root: Path, found: Path | None
) -> Path:
    """Continue ``found`` (an interrupted run), or start a run of ``network`` under ``root``."""
    from sb3_blocks.training.trainer import TrainArgs, resume, start

    if found is not None:
        trainer = resume(TrainArgs(resume=str(found), device=args.device, verbose=args.verbose))
    else:
        trainer = start(
            TrainArgs(
                algo="sac",
                env=FIRST_STAGE,
                n_timesteps=args.budget,
                log_folder=str(root),
                seed=seed,
                device=args.device,
                conf_file=args.conf_file,
                hyperparams=overrides,
                network=network,
                eval_freq=args.eval_freq,
                eval_episodes=args.eval_episodes,
                save_freq=args.save_freq,
                keep_checkpoints=1,
                verbose=args.verbose,
            )
        )
    began = time.perf_counter()
    run_dir = trainer.run()
    print(f"{network} seed {seed}: {run_dir} ({time.perf_counter() - began:.0f} s in this piece)", flush=True)
    return run_dir


def export_run(run_dir: Path, network: str, seed: int, export: Path) -> Path:
    """Copy what the report reads of the finished ``run_dir`` (monitor logs, stage history,
    config) to ``export/<network>/seed_<seed>/sac/<run name>/`` with a :data:`FINISHED`
    marker; the copy is written next to its place and renamed into it, so an interrupted
    export leaves the previous one whole.  Returns the copy."""
    if run_dir.resolve().is_relative_to(export.resolve()):
        return run_dir  # already the exported copy
    target = export / network / f"seed_{seed}" / "sac" / run_dir.name
    staging = target.with_name(target.name + ".partial")
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(run_dir / "monitor", staging / "monitor")
    for name in ("stage_history.json", "config.yml"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, staging / name)
    (staging / FINISHED).write_text(
        json.dumps({"network": network, "seed": seed, "source": str(run_dir), "wall_s": _wall_s(run_dir)}, indent=1)
    )
    if target.exists():
        shutil.rmtree(target)
    staging.rename(target)
    return target


def _wall_s(run_dir: Path) -> float:
    """Training wall time of a run, summed over its pieces (the monitor files' last ``t``)."""
    total = 0.0
    for monitor in sorted(run_dir.glob("monitor/*/*.monitor.csv")):
        lines = monitor.read_text().strip().splitlines()
        if len(lines) > 2:
            total += float(lines[-1].split(",")[2])
    return total


def run_learning(args: argparse.Namespace) -> None:
    from sb3_blocks.evaluation.media import plot_runs
    from sb3_blocks.training.config import parse_overrides

    overrides = parse_overrides(args.hyperparams)
    out = Path(args.log_folder)
    out.mkdir(parents=True, exist_ok=True)
    results: Dict[str, List[Path]] = {network: [] for network in args.networks}
    wall: Dict[str, List[float]] = {network: [] for network in args.networks}
    # Seed-major order: an interrupted benchmark has every network on the first seeds.
    for seed in args.seeds:
        for network in args.networks:
            if args.report_only:
                run_dir = _run_folder(out / network / f"seed_{seed}")
                if run_dir is None or not _finished(run_dir):
                    continue
            else:
                run_dir = train_one(args, network, seed, overrides)
                if run_dir is None:
                    continue
            if args.export:
                print(f"  exported: {export_run(run_dir, network, seed, Path(args.export))}", flush=True)
            results[network].append(run_dir)
            wall[network].append(_wall_s(run_dir))
    results = {network: runs for network, runs in results.items() if runs}
    for network, runs in results.items():
        png = plot_runs(
            [str(r) for r in runs],
            str(out / f"ablation_{network}.png"),
            title=f"network={network}, {FIRST_STAGE.split('_')[1]}, {len(runs)} seed(s)",
        )
        print(f"  curves: {png}", flush=True)
    combined = out / "ablation_success.png"
    _plot_all(results, combined, args.budget, args.window)

    summary = {network: _summary(runs, args.window) for network, runs in results.items()}
    print(
        f"\nFirst stage ({FIRST_STAGE}), {args.budget} env steps, seeds {args.seeds}, evaluation every "
        f"{args.eval_freq} steps on {args.eval_episodes} episodes (mean ± std over seeds)\n"
    )
    header = [
        "network",
        "final eval success",
        "best eval success",
        f"train success (last {args.window} ep.)",
        "steps to 90% eval",
        "wall s / run",
        "seeds",
    ]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for network, s in summary.items():
        cells = [
            network,
            _fmt(s["final"]),
            _fmt(s["best"]),
            _fmt(s["train"]),
            _fmt(s["steps_to_90"], 0),
            _fmt(wall[network], 0),
            str(len(results[network])),
        ]
        print("| " + " | ".join(cells) + " |")
    print(f"\nall networks: {combined}")
    with open(out / "ablation_summary.json", "w") as file:
        json.dump(
            {
                "budget": args.budget,
                "seeds": args.seeds,
                "summary": summary,
                "wall_s": wall,
                "runs": {k: [str(r) for r in v] for k, v in results.items()},
            },
            file,
            indent=1,
        )


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--networks", type=_networks, default=list(NETWORKS), help="comma-separated network names")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0, help="timing: model seed")
    # timing
    parser.add_argument("--n-blocks", type=_ints, default=[1, 3, 6], help="timing: comma-separated N")
    parser.add_argument("--batch", type=int, default=256, help="timing: batch size")
    parser.add_argument("--steps", type=int, default=20, help="timing: gradient steps per timing")
    parser.add_argument("--warmup", type=int, default=3, help="timing: untimed gradient steps first")
    parser.add_argument("--repeats", type=int, default=3, help="timing: timings per cell (median reported)")
    # learning
    parser.add_argument("--learning", action="store_true", help="learning curves instead of timings")
    parser.add_argument("--budget", type=int, default=30_000, help="learning: env steps per run")
    parser.add_argument("--seeds", type=_ints, default=[0, 1, 2], help="learning: comma-separated seeds")
    parser.add_argument("--eval-freq", type=int, default=5000, help="learning: env steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=50, help="learning: episodes per evaluation")
    parser.add_argument(
        "--save-freq", type=int, default=5000, help="learning: env steps between checkpoints (for resuming)"
    )
    parser.add_argument(
        "--report-only", action="store_true", help="learning: table and plots of the finished runs, no training"
    )
    parser.add_argument(
        "--export",
        default=None,
        metavar="DIR",
        help="learning: copy each finished run's curves (monitor, stage history, config) to DIR for a later report",
    )
    parser.add_argument("--window", type=int, default=100, help="learning: training episodes in the table's rate")
    parser.add_argument("--conf-file", default=None, help="learning: hyperparameter file (default hyperparams/sac.yml)")
    parser.add_argument(
        "-params",
        "--hyperparams",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="learning: overrides of the config entry for every run, e.g. learning_starts:100",
    )
    parser.add_argument("-f", "--log-folder", default="logs/ablation", help="learning: where the runs go")
    parser.add_argument("--verbose", type=int, default=0, help="learning: trainer verbosity")
    args = parser.parse_args(argv)

    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    torch.set_num_threads(args.threads)
    if args.learning:
        run_learning(args)
    else:
        run_timing(args)


if __name__ == "__main__":
    main()
