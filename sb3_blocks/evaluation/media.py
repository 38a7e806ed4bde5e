"""Videos, learning curves and attention maps (matplotlib, headless ``Agg`` backend).

* :func:`write_video`: frames -> mp4 (imageio-ffmpeg).
* :func:`load_run_curves` / :func:`plot_runs`: a run folder's monitor logs (episodes, in
  env-step order across resumed pieces and stages) and evaluations (``stage_history.json``)
  -> success rate and return against env steps, stage transitions marked; several runs
  (seeds) of the same configuration are drawn as a mean with a shaded min-max band.
* :func:`plot_generalisation`: success against the number of blocks (stack False and stack
  True single towers), one line per model, from the rows of an evaluation suite.
* :func:`attention_maps` / :func:`plot_attention`: the per-round, per-head GATv2 attention
  between blocks of a graph policy's actor over one episode, as heatmaps.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np
from stable_baselines3.common.monitor import load_results


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_video(frames: Sequence[np.ndarray], path: str, fps: int = 25) -> str:
    """Write ``frames`` (``(H, W, 3)`` uint8) to an mp4 at ``path``."""
    import imageio.v2 as imageio

    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    imageio.mimwrite(path, list(frames), fps=fps, macro_block_size=1)
    return path


# ----------------------------------------------------------------- curves
def load_run_curves(run_dir: str) -> Dict[str, Any]:
    """Training episodes (env steps at each episode's end, return, success) and evaluations
    of a run folder, with the steps at which stages began."""
    run = Path(run_dir)
    monitor = run / "monitor"
    if not monitor.is_dir():
        raise ValueError(f"{run} has no monitor/ folder (not a sb3_blocks run folder)")
    steps, returns, successes = [], [], []
    for piece in sorted(p for p in monitor.iterdir() if p.is_dir()):
        if not any(piece.glob("*monitor.csv")):
            continue
        start = int(piece.name.split("_")[0])
        frame = load_results(str(piece))  # every env's episodes, in time order
        steps += (start + np.cumsum(frame["l"].to_numpy(dtype=np.int64))).tolist()
        returns += frame["r"].astype(float).tolist()
        success = frame["is_success"] if "is_success" in frame else np.full(len(frame), np.nan)
        successes += np.asarray(success, dtype=float).tolist()
    history_file = run / "stage_history.json"
    history = json.loads(history_file.read_text()) if history_file.is_file() else []
    evaluations = [e for stage in history for e in stage.get("evaluations", [])]
    return {
        "steps": np.asarray(steps),
        "returns": np.asarray(returns),
        "successes": np.asarray(successes, dtype=float),
        "eval_steps": np.asarray([e["step"] for e in evaluations]),
        "eval_success": np.asarray([e["success_rate"] for e in evaluations]),
        "eval_return": np.asarray([e["mean_reward"] for e in evaluations]),
        "stages": [(s["started_at_step"], s.get("name", "")) for s in history if s.get("started_at_step") is not None],
    }


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) == 0:
        return x
    window = max(1, min(window, len(x)))
    kernel = np.ones(window) / window
    padded = np.concatenate([np.full(window - 1, x[0]), x])
    return np.convolve(padded, kernel, mode="valid")


def _band(curves: List[tuple], grid: np.ndarray) -> tuple:
    """Mean, min and max over runs on ``grid`` (NaN where no run has data)."""
    values = np.stack([np.interp(grid, s, v, left=np.nan, right=np.nan) for s, v in curves if len(s)])
    with warnings.catch_warnings():  # grid points beyond every run's end are all-NaN columns
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=0), np.nanmin(values, axis=0), np.nanmax(values, axis=0)


def plot_runs(run_dirs: Sequence[str], output: str, window: int = 50, title: Optional[str] = None) -> str:
    """Learning curves of one or more runs (seeds) into a PNG: success rate and return
    against env steps; training episodes smoothed over ``window`` episodes, evaluations as
    markers, stage starts as vertical lines (of the first run)."""
    plt = _pyplot()
    curves = [load_run_curves(r) for r in run_dirs]
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    end = max((c["steps"][-1] for c in curves if len(c["steps"])), default=1)
    grid = np.linspace(0, end, 400)
    for ax, key, eval_key, label in (
        (axes[0], "successes", "eval_success", "success rate"),
        (axes[1], "returns", "eval_return", "episode return"),
    ):
        train = [(c["steps"], _smooth(np.nan_to_num(c[key]), window)) for c in curves]
        mean, low, high = _band(train, grid)
        ax.plot(grid, mean, color="tab:blue", label=f"training (mean of {len(curves)} run(s), {window}-episode window)")
        if len(curves) > 1:
            ax.fill_between(grid, low, high, color="tab:blue", alpha=0.25, label="min-max over runs")
        evals = [(c["eval_steps"], c[eval_key]) for c in curves if len(c["eval_steps"])]
        if evals:
            eval_grid = np.unique(np.concatenate([s for s, _ in evals]))
            e_mean, e_low, e_high = _band(evals, eval_grid)
            ax.plot(eval_grid, e_mean, "o-", color="tab:orange", ms=3, label="evaluation (deterministic)")
            if len(evals) > 1:
                ax.fill_between(eval_grid, e_low, e_high, color="tab:orange", alpha=0.25)
        for step, name in curves[0]["stages"][1:]:
            ax.axvline(step, color="grey", ls="--", lw=1)
            if ax is axes[0]:
                ax.text(step, 1.02, name, rotation=90, fontsize=7, va="bottom", ha="right", color="grey")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.02, 1.02)
    axes[0].legend(loc="lower right", fontsize=8)
    axes[1].set_xlabel("env steps")
    fig.suptitle(title or ", ".join(Path(r).name for r in run_dirs), fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(output) or ".", exist_ok=True)
    fig.savefig(output, dpi=120)
    plt.close(fig)
    return output


#: Line styles and markers that :func:`series_style` cycles through after the ten colours.
_LINESTYLES = ("-", "--", ":", "-.")
_MARKERS = ("o", "s", "^", "D")


def series_style(index: int) -> Dict[str, str]:
    """Colour, line style and marker of the ``index``-th line of a plot: matplotlib's ten
    default colours, then the same colours with the next line style and marker, so that up
    to 40 lines differ from each other (a plot of eleven models once drew two in one style).

    :param index: the line's position, from 0
    :return: ``color``, ``linestyle`` and ``marker`` keyword arguments
    """
    if index < 0:
        raise ValueError(f"a line's index is 0 or more, got {index}")
    cycle = (index // 10) % len(_LINESTYLES)
    return {"color": f"C{index % 10}", "linestyle": _LINESTYLES[cycle], "marker": _MARKERS[cycle]}


def plot_generalisation(models: Mapping[str, Sequence[Dict[str, Any]]], output: str, title: str = "") -> str:
    """Success against N, one panel per ``Stackonly`` value, one line per model.

    :param models: ``{model label: rows}``, rows as written to ``results.json`` by
        :func:`sb3_blocks.evaluation.suite.evaluate_suite` (``env``, ``success_rate``,
        ``success_std``); rows that are not single towers are left out
    :param output: PNG file to write
    :param title: figure title
    :return: ``output``
    """
    from sb3_blocks.envs import parse_env_id

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for index, (label, rows) in enumerate(models.items()):
        style = series_style(index)
        for ax, stack in zip(axes, (False, True)):
            points = sorted(
                (parse_env_id(r["env"]).n_blocks, r["success_rate"], r["success_std"])
                for r in rows
                if parse_env_id(r["env"]).case == "Singletower" and parse_env_id(r["env"]).stack_only == stack
            )
            if points:
                n, mean, std = (np.array(v, dtype=float) for v in zip(*points))
                ax.errorbar(n, mean, yerr=std, ms=4, capsize=3, label=label, **style)
    for ax, stack in zip(axes, (False, True)):
        ax.set_title(f"single tower, stack {stack}", fontsize=9)
        ax.set_xlabel("blocks (N)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (mean +- std over seeds)")
    axes[1].legend(fontsize=7, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(output) or ".", exist_ok=True)
    fig.savefig(output, dpi=120)
    plt.close(fig)
    return output


# -------------------------------------------------------------- attention
def _dense_convs(policy: Any) -> List[Any]:
    from sb3_blocks.models.gatv2 import DenseGATv2Conv

    extractor = getattr(getattr(policy, "actor", policy), "features_extractor", None)
    if extractor is None:
        raise ValueError("the policy has no features extractor")
    convs = [m for m in extractor.modules() if isinstance(m, DenseGATv2Conv)]
    if not convs:
        raise ValueError(
            f"attention maps need a graph policy with the dense GATv2 backend (got {type(extractor).__name__})"
        )
    return convs


def attention_maps(policy: Any, env: Any, seed: int = 0, max_steps: Optional[int] = None) -> np.ndarray:
    """Run one deterministic episode and return the actor's attention weights at every step,
    ``(T, rounds, heads, N, N)``: entry ``[t, r, h, i, j]`` is how much block ``i`` attends
    to block ``j`` in round ``r``, head ``h`` (rows sum to 1 over real blocks)."""
    convs = list(dict.fromkeys(_dense_convs(policy)))  # a shared layer runs once per round
    for conv in convs:
        conv.capture_attention = True
    maps: List[np.ndarray] = []
    rounds: List[np.ndarray] = []

    def record(module: Any, _inputs: Any, _output: Any) -> None:
        rounds.append(module.attention[0, 0].permute(2, 0, 1).cpu().numpy())  # (H, N, N)

    handles = [c.register_forward_hook(record) for c in convs]
    try:
        obs, _ = env.reset(seed=seed)
        while True:
            rounds.clear()
            action, _ = policy.predict(obs, deterministic=True)
            maps.append(np.stack(rounds))
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated or (max_steps is not None and len(maps) >= max_steps):
                break
    finally:
        for handle in handles:
            handle.remove()
        for conv in convs:
            conv.capture_attention = False
            conv.attention = None
    return np.stack(maps)


def plot_attention(maps: np.ndarray, output: str, step: Optional[int] = None, title: str = "") -> str:
    """Heatmaps of ``maps`` (from :func:`attention_maps`): one row per round, one column per
    head, at ``step`` (default: averaged over the episode)."""
    plt = _pyplot()
    data = maps.mean(axis=0) if step is None else maps[step]
    rounds, heads, n, _ = data.shape
    fig, axes = plt.subplots(rounds, heads, figsize=(2.2 * heads + 1, 2.2 * rounds + 0.6), squeeze=False)
    for r in range(rounds):
        for h in range(heads):
            ax = axes[r][h]
            image = ax.imshow(data[r, h], vmin=0.0, vmax=1.0, cmap="viridis")
            ax.set_xticks(range(n), [f"b{j}" for j in range(n)], fontsize=7)
            ax.set_yticks(range(n), [f"b{i}" for i in range(n)], fontsize=7)
            ax.set_title(f"round {r + 1}, head {h + 1}", fontsize=8)
            for i in range(n):
                for j in range(n):
                    ax.text(j, i, f"{data[r, h, i, j]:.2f}", ha="center", va="center", fontsize=6, color="white")
    fig.colorbar(image, ax=axes, shrink=0.6, label="attention of row block to column block")
    when = "mean over the episode" if step is None else f"step {step}"
    fig.suptitle(f"{title} ({when})".strip(), fontsize=9)
    os.makedirs(os.path.dirname(output) or ".", exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output
