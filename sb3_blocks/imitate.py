"""Clone the pick-and-place script into a new GraphSAC model: ``python -m sb3_blocks.imitate``.

Runs the script (its teaching version, ``funnel=True``) with motion noise for ``--episodes``
episodes of ``--env`` (reset seeds ``--seed``, ``--seed + 1``, ...), labels every visited
state with the noiseless script's action, and fits a fresh GraphSAC actor to the labels for
``--updates`` steps (:mod:`sb3_blocks.training.imitation`).  Every ``--eval-every`` steps
the actor's success on ``--eval-episodes`` fresh episodes (deterministic actions, reset seeds
``--eval-seed``, ...; the env with ``--eval-env-kwargs``, by default ``--env-kwargs``) is
printed.  The model is written to ``--output`` (never overwritten),
with ``OUTPUT.json`` beside it (the arguments, the KL records and the evaluations).  Its
critics are untrained: ``python -m sb3_blocks.train -i OUTPUT ...`` with the same
``policy_kwargs`` continues it with SAC (e.g. with ``teacher:script:funnel`` to hold the actor
near the script while the critics learn).  With ``--dagger-rounds R`` the fit is followed
by R DAgger rounds: ``--dagger-episodes`` episodes of the actor's own samples (reset seeds
after the script's), labelled by the script, join the states, and the actor is fitted on all
of them for ``--dagger-updates`` more updates.  ``--replay-buffer PATH`` also writes the scripted
transitions as a HER replay buffer for ``train -i OUTPUT --replay-buffer PATH`` (SAC on
top of the clone, its critics fitted on the script's episodes; with ``bc_coef`` they count
as demonstrations).  ``--final-learning-rate`` decays Adam's rate
linearly over all the updates; ``--ema`` keeps an exponential moving average of the actor's
weights, which the evaluations read and the model saves.  Example (3-block towers, ~15 minutes on one core)::

    E3=FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    python -m sb3_blocks.imitate --env $E3 --env-kwargs max_blocks:3 --episodes 3000 \\
        --updates 40000 --output clone.zip
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

#: The default network: README's 3-block model's (64 wide, residual rounds, input
#: normalisation).  The same blind to the velocities (``ignore_velocities=True``) cloned worse
#: (BENCHMARKS.md, forty-ninth session).
POLICY_KWARGS = "dict(net_arch=[64, 64, 64], features_extractor_kwargs=dict(normalize_input=True, residual=True))"


#: The default room in ``--replay-buffer``'s buffer for the SAC run's own transitions.
RUN_ROOM = 300_000


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sb3_blocks.imitate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--env", required=True, help="a FetchBlockConstruction env id (Dictstate observations)")
    p.add_argument("--env-kwargs", nargs="*", default=[], help="the env's arguments, key:value (e.g. max_blocks:3)")
    p.add_argument("--episodes", type=int, default=1000, help="scripted episodes to learn from (default 1000)")
    p.add_argument(
        "--noise",
        type=float,
        default=0.3,
        help="the largest spread of the script's motion noise; each episode's is drawn in [0, NOISE] (default 0.3)",
    )
    p.add_argument("--teacher", default="script:funnel", help="script:funnel (default) or script: which labels")
    p.add_argument("--updates", type=int, default=30000, help="actor updates (default 30000)")
    p.add_argument("--batch-size", type=int, default=256, help="states per update (default 256)")
    p.add_argument("--learning-rate", type=float, default=1e-3, help="Adam's learning rate (default 1e-3)")
    p.add_argument(
        "--final-learning-rate",
        type=float,
        default=None,
        help="decay Adam's learning rate linearly to this over all the updates, DAgger's included (default: constant)",
    )
    p.add_argument(
        "--ema",
        type=float,
        default=None,
        metavar="DECAY",
        help="keep an exponential moving average of the actor's weights with this decay in [0, 1) (e.g. 0.999); "
        "the evaluations and the saved model use it (default: none)",
    )
    p.add_argument(
        "--velocity-dropout",
        type=float,
        default=0.0,
        help="the share of each batch's states fitted with their velocities set to 0 (at rest), so that the actor "
        "learns to choose from the positions (default 0)",
    )
    p.add_argument(
        "--policy-kwargs", default=POLICY_KWARGS, help=f"the GraphSAC policy_kwargs (default {POLICY_KWARGS})"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="first reset seed of the scripted episodes, and the model's seed"
    )
    p.add_argument(
        "--dagger-rounds",
        type=int,
        default=0,
        help="DAgger rounds after the first fit: the actor's own episodes, labelled by the script, join the states "
        "and the actor is fitted again (default 0: none)",
    )
    p.add_argument("--dagger-episodes", type=int, default=500, help="the actor's episodes per round (default 500)")
    p.add_argument("--dagger-updates", type=int, default=10000, help="updates after each round (default 10000)")
    p.add_argument("--eval-every", type=int, default=5000, help="updates between evaluations (default 5000)")
    p.add_argument("--eval-episodes", type=int, default=20, help="fresh episodes per evaluation (default 20; 0: none)")
    p.add_argument("--eval-seed", type=int, default=1_000_000, help="first reset seed of the evaluations")
    p.add_argument(
        "--eval-env-kwargs",
        nargs="*",
        default=None,
        help="the evaluation env's arguments, key:value (default: --env-kwargs), e.g. to evaluate on standard "
        "starts a clone of rollouts from p_start_crowded:0.5",
    )
    p.add_argument(
        "--replay-buffer",
        default=None,
        metavar="PATH",
        help="also write the scripted episodes' transitions (executed actions, marked info['scripted']) as a HER "
        "replay buffer pickle for `python -m sb3_blocks.train -i OUTPUT --replay-buffer PATH` (must not exist)",
    )
    p.add_argument(
        "--buffer-size",
        type=int,
        default=None,
        help="that buffer's capacity (default: the scripted transitions plus 300000 for the run's own)",
    )
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--output", required=True, help="the model zip to write (must not exist)")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3.common.buffers import DictReplayBuffer
    from stable_baselines3.common.utils import LinearSchedule

    import sb3_blocks  # noqa: F401  (registers the envs)
    from sb3_blocks.envs.registration import check_env_id
    from sb3_blocks.evaluation.suite import EvaluationError
    from sb3_blocks.models import GraphSAC, GraphSACPolicy
    from sb3_blocks.models.teacher import SCRIPT_TEACHERS
    from sb3_blocks.training.averaging import save_model, success_scorer, zip_path
    from sb3_blocks.training.config import ConfigError, evaluate_string, parse_overrides
    from sb3_blocks.training.imitation import (
        DemonstrationBuffer,
        actor_average,
        clone_script,
        collect_policy_states,
        collect_script_states,
        script_labels,
        use_average,
    )

    def fail(message: str) -> int:
        print(f"sb3_blocks.imitate: error: {message}", file=sys.stderr)
        return 2

    output = zip_path(args.output)
    record = output.with_suffix(".json")
    buffer_path = None if args.replay_buffer is None else Path(args.replay_buffer)
    for path in (output, record, *([buffer_path] if buffer_path is not None else [])):
        if path.exists():
            return fail(f"{path} exists; give another --output or remove it")
    if args.teacher not in SCRIPT_TEACHERS:
        return fail(f"--teacher must be one of {', '.join(sorted(SCRIPT_TEACHERS))}, got {args.teacher!r}")
    for flag, value in (
        ("--updates", args.updates),
        ("--eval-every", args.eval_every),
        ("--dagger-episodes", args.dagger_episodes),
        ("--dagger-updates", args.dagger_updates),
    ):
        if value < 1:
            return fail(f"{flag} must be >= 1, got {value}")
    if args.dagger_rounds < 0:
        return fail(f"--dagger-rounds must be >= 0, got {args.dagger_rounds}")
    if args.eval_episodes < 0:
        return fail(f"--eval-episodes must be >= 0, got {args.eval_episodes}")
    if not 0.0 <= args.velocity_dropout <= 1.0:
        return fail(f"--velocity-dropout must be in [0, 1], got {args.velocity_dropout}")
    if args.ema is not None and not 0.0 <= args.ema < 1.0:
        return fail(f"--ema must be in [0, 1), got {args.ema}")
    for flag, value in (("--learning-rate", args.learning_rate), ("--final-learning-rate", args.final_learning_rate)):
        if value is not None and not value > 0.0:
            return fail(f"{flag} must be > 0, got {value}")
    try:
        check_env_id(args.env)
        env_kwargs = parse_overrides(args.env_kwargs, "env kwarg")
        policy_kwargs = evaluate_string(args.policy_kwargs)
        if not isinstance(policy_kwargs, dict):
            raise ConfigError(f"--policy-kwargs must be a dict, got {args.policy_kwargs!r}")
        env = gym.make(args.env, **env_kwargs)
        demos = None
        if buffer_path is not None:
            steps = env.spec.max_episode_steps if env.spec is not None else None
            if not steps:
                raise ConfigError(f"--replay-buffer needs an env with a time limit; {args.env} has none")
            needed = args.episodes * steps
            capacity = needed + RUN_ROOM if args.buffer_size is None else args.buffer_size
            if capacity < needed:
                raise ConfigError(
                    f"--buffer-size {capacity} cannot hold the {args.episodes} scripted episodes ({needed} transitions)"
                )
            demos = DemonstrationBuffer(env, capacity)
        elif args.buffer_size is not None:
            raise ConfigError("--buffer-size needs --replay-buffer")
        model = GraphSAC(
            GraphSACPolicy,
            env,
            policy_kwargs=policy_kwargs,
            learning_rate=args.learning_rate,
            replay_buffer_class=DictReplayBuffer,
            buffer_size=1,
            seed=args.seed,
            device=args.device,
        )
        eval_kwargs = env_kwargs if args.eval_env_kwargs is None else parse_overrides(args.eval_env_kwargs, "env kwarg")
        score = (
            success_scorer(args.env, args.eval_episodes, args.eval_seed, eval_kwargs) if args.eval_episodes else None
        )
        start = time.time()
        states, solved = collect_script_states(
            env,
            args.episodes,
            args.noise,
            args.seed,
            funnel=args.teacher == "script:funnel",
            on_step=None if demos is None else demos.add,
        )
        size = len(states["observation"])
        print(
            f"[sb3_blocks.imitate] {args.episodes} scripted episodes, {size} states, the noisy script solved "
            f"{solved:.3f} ({time.time() - start:.0f}s)",
            flush=True,
        )
        labels = script_labels(states, args.teacher)
        total = args.updates + args.dagger_rounds * args.dagger_updates
        schedule = (
            None
            if args.final_learning_rate is None
            else LinearSchedule(args.learning_rate, args.final_learning_rate, 1.0)
        )
        average = None if args.ema is None else actor_average(model, args.ema)
        records: List[Tuple[int, float]] = []
        evaluations: List[Tuple[int, float]] = []
        rounds: List[Dict[str, Any]] = []
        done = 0

        def report(offset: int, step: int, kl: float) -> None:
            print(f"[sb3_blocks.imitate] update {offset + step}: KL {kl:.3f} ({time.time() - start:.0f}s)", flush=True)

        def fit(updates: int) -> None:
            nonlocal done
            end = done + updates
            while done < end:
                steps = min(args.eval_every, end - done)
                segment = clone_script(
                    model,
                    states,
                    labels,
                    steps,
                    args.batch_size,
                    seed=args.seed + done,
                    on_log=functools.partial(report, done),
                    learning_rate=schedule,
                    done=done,
                    total=total,
                    average=average,
                    velocity_dropout=args.velocity_dropout,
                )
                records.extend((done + step, kl) for step, kl in segment)
                done += steps
                if score is not None:
                    trained = None if average is None else use_average(model, average)
                    success = score(model)
                    if trained is not None:
                        model.actor.load_state_dict(trained)
                    evaluations.append((done, success))
                    print(
                        f"[sb3_blocks.imitate] update {done}: success {success:.3f} of {args.eval_episodes} "
                        "fresh episodes",
                        flush=True,
                    )

        fit(args.updates)
        for round_ in range(1, args.dagger_rounds + 1):
            own, own_success = collect_policy_states(
                env, model, args.dagger_episodes, seed=args.seed + args.episodes + (round_ - 1) * args.dagger_episodes
            )
            own_labels = script_labels(own, args.teacher)
            states = {key: np.concatenate([states[key], own[key]]) for key in states}
            labels = (torch.cat([labels[0], own_labels[0]]), torch.cat([labels[1], own_labels[1]]))
            size = len(states["observation"])
            rounds.append({"round": round_, "policy_success": own_success, "states": size, "at_update": done})
            print(
                f"[sb3_blocks.imitate] DAgger round {round_}: {args.dagger_episodes} episodes of the actor's samples "
                f"(solved {own_success:.3f}), {size} states in all",
                flush=True,
            )
            fit(args.dagger_updates)
    except (ConfigError, EvaluationError, ValueError) as error:
        return fail(str(error))
    if average is not None:
        use_average(model, average)
    save_model(model, output)
    if demos is not None and buffer_path is not None:
        demos.save(buffer_path)
        print(f"[sb3_blocks.imitate] {buffer_path}: {demos.buffer.size()} transitions", flush=True)
    record.write_text(
        json.dumps(
            {
                "args": vars(args),
                "states": size,
                "script_success": solved,
                "kl": records,
                "evaluations": evaluations,
                "dagger_rounds": rounds,
                "eval_seed": args.eval_seed,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"[sb3_blocks.imitate] {output} ({record})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
