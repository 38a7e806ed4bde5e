"""Quick start: build a FetchBlockConstruction env, run one episode, save a rendered frame.

Run headless with ``MUJOCO_GL=egl`` (or ``osmesa``)::

    MUJOCO_GL=egl python examples/quickstart.py --video --env \
        FetchBlockConstruction_2Blocks_SparseReward_DictstateObs_84Rendersize_FalseStackonly_PyramidCase-v1

It runs a random policy (training comes with ``python -m sb3_blocks.train``), prints the
episode's return and success, and writes the first frame to ``videos/quickstart.png`` and,
with ``--video``, the whole episode to ``videos/quickstart.mp4``.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import sb3_blocks  # noqa: E402,F401  (registers the envs)

DEFAULT_ENV = (
    "FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_84Rendersize_TrueStackonly_SingletowerCase-v1"
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default=DEFAULT_ENV, help="a FetchBlockConstruction id")
    parser.add_argument("--seed", type=int, default=0, help="reset seed")
    parser.add_argument("--size", type=int, default=480, help="frame width and height in pixels")
    parser.add_argument("--output", default="videos", help="folder for quickstart.png / quickstart.mp4")
    parser.add_argument("--video", action="store_true", help="also write the episode as an mp4")
    args = parser.parse_args(argv)

    import imageio.v2 as imageio

    try:
        env = gym.make(args.env, render_mode="rgb_array", width=args.size, height=args.size)
    except (ValueError, gym.error.Error) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    obs, info = env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    os.makedirs(args.output, exist_ok=True)
    frames = [env.render()]
    episode_return, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        episode_return += reward
        steps += 1
        if args.video:
            frames.append(env.render())
        if terminated or truncated:
            break
    frame_path = os.path.join(args.output, "quickstart.png")
    imageio.imwrite(frame_path, frames[0])
    print(f"env: {args.env}")
    print(f"observation: { ({k: v.shape for k, v in obs.items()}) }")
    print(f"episode: {steps} steps, return {episode_return:.1f}, success {bool(info['is_success'])}")
    print(f"frame: {frame_path} ({frames[0].shape[1]}x{frames[0].shape[0]}, pixel std {np.std(frames[0]):.1f})")
    if args.video:
        video_path = os.path.join(args.output, "quickstart.mp4")
        imageio.mimwrite(video_path, frames, fps=env.metadata["render_fps"])
        print(f"video: {video_path} ({len(frames)} frames)")
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
