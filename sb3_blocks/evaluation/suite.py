"""Evaluate a saved model on any FetchBlockConstruction env (any number of blocks).

* :func:`load_model` / :func:`policy_for`: a model zip (or a run folder) -> a policy for a
  *target* env; graph policies are rebuilt for the target's observation space and take the
  saved weights (they do not depend on N); other policies must match the space exactly.
* :func:`run_episodes`: success, return, length and the failure mode of each episode.
* :func:`evaluate_suite`: several envs x seeds -> per-env summary (success mean / std over
  seeds, return, length, failure counts), written as markdown, CSV and JSON.
* :func:`curve_table`: the single-tower rows as success against N (the ``generalisation``
  suite's table; :func:`sb3_blocks.evaluation.media.plot_generalisation` draws it).

Failure modes (Azize 2021, section 6.4), from the episode's block states, for failed episodes:

* ``fallen``: at the end some block's centre is below the table top (knocked off);
* ``toppled``: every block was placed at some step but not at the end (the finished
  construction fell apart);
* ``timeout``: never finished, nothing fallen: time ran out with blocks unplaced.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_blocks.envs import EnvId, format_env_id, make_env, parse_env_id
from sb3_blocks.envs.ids import STEPS_PER_BLOCK
from sb3_blocks.envs.rewards import split_goal
from sb3_blocks.envs.scene import TABLE_HALF_SIZE, TABLE_POS
from sb3_blocks.evaluation.media import write_video
from sb3_blocks.models.algorithms import algorithms, load_networks, saved_algorithm

#: z of the table top.
TABLE_TOP = TABLE_POS[2] + TABLE_HALF_SIZE[2]


def _table_id(n_blocks: int, stack_only: bool, case: str) -> str:
    return format_env_id(EnvId(n_blocks=n_blocks, reward_type="Incremental", stack_only=stack_only, case=case))


#: Azize 2021, Table 1: an agent trained on stacking 3 blocks, evaluated zero-shot:
#: ``(label, env id, paper's success rate, its +- std)``.
TABLE1: Tuple[Tuple[str, str, Optional[float], Optional[float]], ...] = (
    ("3Blocks Stack-True", _table_id(3, True, "Singletower"), 1.0, None),
    ("4Blocks Stack-True", _table_id(4, True, "Singletower"), 0.0, None),
    ("3Blocks MultipleTowers", _table_id(3, False, "Multitower"), 0.905, 0.03),
    ("3Blocks Pyramid", _table_id(3, False, "Pyramid"), 0.87, 0.05),
    ("4Blocks Stack-False", _table_id(4, False, "Singletower"), 0.79, 0.03),
    ("4Blocks MultipleTowers", _table_id(4, False, "Multitower"), 0.63, 0.1),
    ("4Blocks Pyramid", _table_id(4, False, "Pyramid"), 0.59, 0.07),
    ("5Blocks Stack-False", _table_id(5, False, "Singletower"), 0.47, 0.05),
)
#: Generalisation over the number of blocks: single towers of N = 1..6 blocks, stack False
#: and stack True, standard start (issue 13's curve).  No paper figures.
GENERALISATION: Tuple[Tuple[str, str, Optional[float], Optional[float]], ...] = tuple(
    (f"{n}Blocks Stack-{stack}", _table_id(n, stack, "Singletower"), None, None)
    for stack in (False, True)
    for n in range(1, 7)
)
SUITES = {"table1": TABLE1, "generalisation": GENERALISATION}


class EvaluationError(ValueError):
    """A model that cannot be evaluated on the requested env; the message says why."""


def resolve_model_path(path: str) -> Path:
    """A model zip, or a run folder (its ``best_model.zip``, else ``model.zip``)."""
    candidate = Path(path)
    if candidate.is_dir():
        for name in ("best_model.zip", "model.zip"):
            if (candidate / name).is_file():
                return candidate / name
        raise EvaluationError(f"{candidate} holds neither best_model.zip nor model.zip")
    if not candidate.is_file():
        raise EvaluationError(f"model not found: {candidate}")
    return candidate


def load_model(path: str, device: str = "cpu") -> BaseAlgorithm:
    """Load a saved SB3 model without its env (no replay buffer is allocated).

    The algorithm that saved it (:func:`~sb3_blocks.models.algorithms.saved_algorithm`, from
    its policy class) is tried first (so a TQC zip loads as TQC, not as the SAC that would
    also accept it), then the others.

    Security: the zip is a pickle and loading it runs the code it holds; load only files you
    trust."""
    model_path = resolve_model_path(path)
    errors = []
    candidates = dict(algorithms())
    owner = saved_algorithm(model_path)  # None for an unreadable zip: the loop reports it for every algorithm
    order = ([owner] if owner else []) + [name for name in candidates if name != owner]
    for name, algo in ((name, candidates[name]) for name in order):
        try:
            return load_networks(algo, model_path, device)
        except Exception as error:  # not this algorithm's zip (or not a zip): try the next one
            errors.append(f"{name}: {str(error).splitlines()[0] if str(error) else type(error).__name__}")
    raise EvaluationError(f"cannot load {model_path} as an SB3 model ({'; '.join(errors)})")


def policy_for(model: BaseAlgorithm, observation_space: gym.spaces.Space) -> BasePolicy:
    """The model's policy, rebuilt for ``observation_space`` when it differs.

    :raises EvaluationError: when the policy's weights depend on the number of blocks
    """
    policy = model.policy
    if policy.observation_space == observation_space:
        return policy
    try:
        rebuilt = type(policy)(
            observation_space, policy.action_space, lambda _: 0.0, **getattr(model, "policy_kwargs", {})
        ).to(model.device)
        rebuilt.load_state_dict(policy.state_dict(), strict=True)
    except (RuntimeError, ValueError, KeyError, TypeError) as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise EvaluationError(
            f"{type(policy).__name__} cannot run on a different number of blocks (its weights depend on the "
            f"observation size; use a graph policy such as GraphSACPolicy): {first}"
        ) from error
    rebuilt.set_training_mode(False)
    return rebuilt


@dataclasses.dataclass
class Episode:
    """One evaluation episode."""

    success: bool
    episode_return: float
    length: int
    failure: Optional[str]  # None, "fallen", "toppled" or "timeout"


def failure_mode(
    block_z_final: np.ndarray, ever_complete: bool, success: bool, table_top: float = TABLE_TOP
) -> Optional[str]:
    """The failure mode of an episode from its final block heights (see module docstring)."""
    if success:
        return None
    if np.any(np.asarray(block_z_final) < table_top):
        return "fallen"
    if ever_complete:
        return "toppled"
    return "timeout"


def run_episodes(
    policy: BasePolicy,
    env: gym.Env,
    n_episodes: int,
    seed: int,
    deterministic: bool = True,
    frames: Optional[List[np.ndarray]] = None,
    max_steps: Optional[int] = None,
) -> List[Episode]:
    """Run ``n_episodes`` (reset seeds ``seed, seed + 1, ...``); with ``frames``, record the
    first episode's rendered frames into it.  An episode ends when the env says so or after
    ``max_steps`` (default: the env's time limit, else 50 steps per block)."""
    episodes = []
    spec_limit = getattr(env.spec, "max_episode_steps", None) if env.spec is not None else None
    for k in range(n_episodes):
        obs, info = env.reset(seed=seed + k)
        limit = max_steps or spec_limit or STEPS_PER_BLOCK * int(info.get("n_blocks", 1))
        record = frames is not None and k == 0
        if record:
            frames.append(env.render())  # type: ignore[union-attr, arg-type]
        total, length, ever = 0.0, 0, bool(info.get("is_success", 0.0))
        while True:
            action, _ = policy.predict(obs, deterministic=deterministic)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            length += 1
            ever = ever or bool(info.get("is_success", 0.0))
            if record:
                frames.append(env.render())  # type: ignore[union-attr, arg-type]
            if terminated or truncated or length >= limit:
                break
        success = bool(info.get("is_success", 0.0))
        n = int(info.get("n_blocks", 0)) or None
        block_z = split_goal(obs["achieved_goal"])[0][:n, 2]
        episodes.append(Episode(success, total, length, failure_mode(block_z, ever, success)))
    return episodes


def record_video(model: Any, make_env: Callable[[], Any], path: str, seed: int = 0, max_steps: int = 1000) -> str:
    """Run one deterministic episode of ``model`` on ``make_env()`` into an mp4.

    :param model: an SB3 model (or anything :func:`run_episodes` runs)
    :param make_env: builds an env with ``render_mode="rgb_array"`` (closed afterwards)
    :param path: the mp4 to write
    :param seed: the episode's reset seed
    :param max_steps: the most steps the episode may take
    :return: ``path``
    """
    env = make_env()
    frames: List[Any] = []
    try:
        run_episodes(model, env, 1, seed, frames=frames, max_steps=max_steps)
    finally:
        env.close()
    return write_video(frames, path, fps=env.metadata.get("render_fps", 25))


def summarise(per_seed: Dict[int, List[Episode]]) -> Dict[str, Any]:
    """Success mean / std over seeds, mean return and length, failure counts."""
    rates = [np.mean([e.success for e in eps]) for eps in per_seed.values()]
    everything = [e for eps in per_seed.values() for e in eps]
    failures = {name: sum(e.failure == name for e in everything) for name in ("fallen", "toppled", "timeout")}
    return {
        "success_rate": float(np.mean(rates)),
        "success_std": float(np.std(rates)),
        "mean_return": float(np.mean([e.episode_return for e in everything])),
        "mean_length": float(np.mean([e.length for e in everything])),
        "episodes": len(everything),
        "seeds": list(per_seed),
        **{f"failures_{k}": v for k, v in failures.items()},
    }


def evaluate_suite(
    model_path: str,
    env_ids: Sequence[Tuple[str, str]],
    episodes: int = 20,
    seeds: Sequence[int] = (0, 1, 2),
    deterministic: bool = True,
    save_video: bool = False,
    output: str = "evaluation",
    device: str = "cpu",
    paper: Optional[Dict[str, Tuple[Optional[float], Optional[float]]]] = None,
    video_size: int = 320,
    max_steps: Optional[int] = None,
    env_kwargs: Optional[Dict[str, Any]] = None,
    on_row: Optional[Callable[[Dict[str, Any]], None]] = None,
) -> List[Dict[str, Any]]:
    """Evaluate one model on ``env_ids`` (``(label, id)`` pairs); write ``results.md``,
    ``results.csv``, ``results.json`` and, with ``save_video``, ``<label>.mp4`` to ``output``.

    :param model_path: a model zip or a run folder
    :param env_ids: ``(label, env id)`` pairs
    :param episodes: episodes per seed
    :param seeds: evaluation seeds (episode ``k`` of seed ``s`` resets with ``1000 s + k``)
    :param deterministic: use the policy's mean action
    :param save_video: record the first episode of the first seed per env
    :param output: output folder
    :param device: torch device
    :param paper: optional ``{label: (mean, std)}`` to print beside ours
    :param video_size: width and height of video frames
    :param max_steps: cut episodes after this many steps (default: the env's limit, 50 N)
    :param env_kwargs: constructor arguments of every evaluation env (e.g.
        ``{"p_start_in_gripper": 1.0}``); recorded in ``results.json``
    :param on_row: called with each env's summary as soon as that env is done; the results
        files are rewritten after every env too, so a long suite that is stopped keeps them
    :return: one summary dict per env
    """
    if episodes < 1 or not seeds:
        raise EvaluationError("need at least one episode and one seed")
    model = load_model(model_path, device)
    env_kwargs = dict(env_kwargs or {})
    os.makedirs(output, exist_ok=True)
    rows = []
    for label, env_id in env_ids:
        kwargs: Dict[str, Any] = dict(env_kwargs)
        if save_video:
            kwargs.update(render_mode="rgb_array", width=video_size, height=video_size)
        env = make_env(env_id, **kwargs)
        policy = policy_for(model, env.observation_space)
        per_seed: Dict[int, List[Episode]] = {}
        frames: List[np.ndarray] = []
        for i, seed in enumerate(seeds):
            per_seed[seed] = run_episodes(
                policy, env, episodes, 1000 * seed, deterministic, frames if save_video and i == 0 else None, max_steps
            )
        env.close()
        row = {"label": label, "env": env_id, "env_kwargs": env_kwargs, **summarise(per_seed)}
        if save_video and frames:
            row["video"] = write_video(frames, os.path.join(output, f"{_slug(label)}.mp4"))
        rows.append(row)
        write_results(rows, output, model_path, paper)
        if on_row is not None:
            on_row(row)
    return rows


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")


def markdown_table(
    rows: List[Dict[str, Any]], paper: Optional[Dict[str, Tuple[Optional[float], Optional[float]]]] = None
) -> str:
    """Table 1's layout: one column per env, success mean (+- std over seeds)."""

    def cell(mean: Optional[float], std: Optional[float]) -> str:
        if mean is None:
            return "n/a"
        return f"{mean:.2f}" + ("" if std is None else f" (+- {std:.2f})")

    header = "| | " + " | ".join(r["label"] for r in rows) + " |"
    lines = [header, "|---" * (len(rows) + 1) + "|"]
    lines.append("| ours | " + " | ".join(cell(r["success_rate"], r["success_std"]) for r in rows) + " |")
    if paper:
        lines.append("| Azize 2021 | " + " | ".join(cell(*paper.get(r["label"], (None, None))) for r in rows) + " |")
    lines.append("| mean return | " + " | ".join(f"{r['mean_return']:.1f}" for r in rows) + " |")
    lines.append("| mean length | " + " | ".join(f"{r['mean_length']:.0f}" for r in rows) + " |")
    for name in ("fallen", "toppled", "timeout"):
        lines.append(f"| failures: {name} | " + " | ".join(str(r[f"failures_{name}"]) for r in rows) + " |")
    return "\n".join(lines) + "\n"


def curve_table(rows: List[Dict[str, Any]]) -> str:
    """Success against the number of blocks: one line per ``Stackonly`` value, one column
    per N, for the single-tower rows of ``rows`` (other cases are left out)."""
    cells: Dict[bool, Dict[int, str]] = {}
    for row in rows:
        env_id = parse_env_id(row["env"])
        if env_id.case != "Singletower":
            continue
        cells.setdefault(env_id.stack_only, {})[env_id.n_blocks] = (
            f"{row['success_rate']:.2f} (+- {row['success_std']:.2f})"
        )
    counts = sorted({n for line in cells.values() for n in line})
    lines = ["| stack | " + " | ".join(f"N = {n}" for n in counts) + " |", "|---" * (len(counts) + 1) + "|"]
    for stack in sorted(cells):
        lines.append(f"| {stack} | " + " | ".join(cells[stack].get(n, "n/a") for n in counts) + " |")
    return "\n".join(lines) + "\n"


def write_results(
    rows: List[Dict[str, Any]],
    output: str,
    model_path: str,
    paper: Optional[Dict[str, Tuple[Optional[float], Optional[float]]]] = None,
) -> None:
    out = Path(output)
    (out / "results.md").write_text(f"Model: `{model_path}`\n\n" + markdown_table(rows, paper))
    (out / "results.json").write_text(json.dumps({"model": str(model_path), "results": rows}, indent=2))
    fields = [k for k in rows[0] if k != "seeds"] if rows else []
    with open(out / "results.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
