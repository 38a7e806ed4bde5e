"""Training success by how the episode started, from a checkpoint's replay buffer.

The training envs mix helped starts (blocks at their goals, a block in the gripper, the open
gripper just above a block) with the standard one, and the monitor logs only say whether an
episode succeeded.  This reads the real (not relabelled) episodes of a checkpoint's
``replay_buffer.pkl``, classifies each by its first observation and prints the success rate
and the share of each block placed at the end, per class, for the last ``--fraction`` of the
episodes.  Classes: which blocks start within 5 cm of their goals, and ``in_gripper`` (a
block within 2 cm of the gripper), ``near`` (a block within 11 cm of it, below it) or
``table``.

The pickle is loaded as it is: only for checkpoints you made (see README, Security)::

    python benchmarks/replay_by_start.py RUN_DIR/checkpoints/step_000000050000/replay_buffer.pkl --fraction 0.4
"""

from __future__ import annotations

import argparse
import pickle
import sys
from typing import Dict, List, Optional, Tuple

import numpy as np

import sb3_blocks  # noqa: F401  (the buffer's classes)
from sb3_blocks.models.graph import BLOCK_DIM, GOAL_DIM, ROBOT_DIM

PLACED = 0.05  # the envs' distance_threshold


def classify(path: str, fraction: float) -> Tuple[int, Dict[Tuple[str, str], List[np.ndarray]]]:
    """``(episodes read, {(at goal, start kind): [placed per block of each episode]})``.

    :param path: a ``replay_buffer.pkl`` of a HER run with one env
    :param fraction: the newest share of the stored episodes to read (by age, also when
        the buffer is full and its newest entries lie before its oldest)
    """
    with open(path, "rb") as file:
        buffer = pickle.load(file)  # noqa: S301  (a checkpoint of one's own run)
    size = buffer.buffer_size if buffer.full else buffer.pos
    obs = buffer.observations["observation"][:size, 0]
    desired = buffer.observations["desired_goal"][:size, 0]
    achieved = buffer.next_observations["achieved_goal"][:size, 0]
    starts, lengths = buffer.ep_start[:size, 0], buffer.ep_length[:size, 0]
    n = (obs.shape[1] - ROBOT_DIM) // BLOCK_DIM
    # A full buffer is a ring whose oldest entry is at pos: order the episodes by age.
    age = (np.arange(size) - (buffer.pos if buffer.full else 0)) % size
    firsts = np.flatnonzero((np.arange(size) == starts) & (lengths > 0))  # ended episodes
    firsts = firsts[np.argsort(age[firsts], kind="stable")]
    firsts = firsts[int(len(firsts) * (1 - fraction)) :]
    classes: Dict[Tuple[str, str], List[np.ndarray]] = {}
    for first in firsts:
        if age[first] + lengths[first] > size:
            continue  # runs past the newest entry: not a whole episode
        last = (first + lengths[first] - 1) % size
        grip = obs[first, :3]
        blocks = obs[first, ROBOT_DIM:].reshape(n, BLOCK_DIM)[:, :3]
        goals = desired[first, :-GOAL_DIM].reshape(n, GOAL_DIM)
        at_goal = tuple(int(i) for i in np.flatnonzero(np.linalg.norm(blocks - goals, axis=1) < PLACED))
        distance = np.linalg.norm(blocks - grip, axis=1)
        if distance.min() < 0.02:
            kind = "in_gripper"
        elif distance.min() < 0.11 and blocks[distance.argmin(), 2] < grip[2]:
            kind = "near"
        else:
            kind = "table"
        end = achieved[last, :-GOAL_DIM].reshape(n, GOAL_DIM) - desired[last, :-GOAL_DIM].reshape(n, GOAL_DIM)
        classes.setdefault((f"at goal {list(at_goal)}", kind), []).append(np.linalg.norm(end, axis=1) < PLACED)
    return sum(len(v) for v in classes.values()), classes


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("buffer", help="a checkpoint's replay_buffer.pkl")
    p.add_argument("--fraction", type=float, default=0.25, help="last share of the episodes to read (0.25)")
    args = p.parse_args(argv)
    if not 0 < args.fraction <= 1:
        p.error(f"--fraction must be in (0, 1], got {args.fraction}")
    total, classes = classify(args.buffer, args.fraction)
    print(f"{total} episodes")
    print("| start | episodes | success | placed per block |")
    print("|---|---|---|---|")
    for (at_goal, kind), placed in sorted(classes.items()):
        stacked = np.array(placed)
        share = " / ".join(f"{v:.2f}" for v in stacked.mean(axis=0))
        print(f"| {at_goal}, {kind} | {len(placed)} | {stacked.all(axis=1).mean():.2f} | {share} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
