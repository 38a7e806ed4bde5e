"""The README's video of the clone: ``python benchmarks/results/script_clone/make_video.py``.

Checks that the 12 episodes from reset seed 3000 on succeed (deterministic actions), then
records seed 3007 into ``videos/three_block_clone.mp4`` and writes every third frame at
200 px as ``videos/three_block_clone.gif`` (headless: ``MUJOCO_GL=egl``).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402

import sb3_blocks  # noqa: E402, F401  (registers the envs)
from sb3_blocks.evaluation.suite import load_model, policy_for, record_video  # noqa: E402

MODEL = "benchmarks/results/script_clone/dropout_6000_model.zip"
ENV = "FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1"

torch.set_num_threads(1)
env = gym.make(ENV, max_blocks=3)
policy = policy_for(load_model(MODEL), env.observation_space)
solved = []
for seed in range(3000, 3012):
    obs, _ = env.reset(seed=seed)
    done, info = False, {}
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    solved.append(bool(info["is_success"]))
print("reset seeds 3000-3011 solved:", solved)
path = record_video(
    policy,
    lambda: gym.make(ENV, max_blocks=3, render_mode="rgb_array", width=320, height=320),
    "videos/three_block_clone.mp4",
    seed=3007,
    max_steps=150,
)
frames = iio.imread(path, index=None)[::3]
small = [np.asarray(Image.fromarray(frame).resize((200, 200), Image.LANCZOS)) for frame in frames]
iio.imwrite("videos/three_block_clone.gif", small, duration=90, loop=0)
print(path, "and videos/three_block_clone.gif,", len(small), "frames")
