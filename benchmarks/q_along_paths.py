"""The critic's value along the policy's own path and along a scripted approach to block 0.

Question: from the standard 2-block start, does the critic rate the states the policy drives
to (away from the blocks) above the states of an approach to block 0?  For reset seeds
1000-1005 of the 2-block stack-True env, this runs 25 steps twice from the same start: the
deterministic policy, and a scripted move to 8 cm above block 0, then down onto it (fingers
open).  It prints ``min(Q1, Q2)(s, pi(s))`` at steps 0, 8, 16, 24 of each and the final
distance of the gripper to block 0.  The model zip is a pickle: only for models you trust::

    python benchmarks/q_along_paths.py MODEL_ZIP
"""

import sys

import gymnasium as gym
import numpy as np
import torch

import sb3_blocks  # noqa: F401  (registers the envs)
from sb3_blocks.envs.rewards import split_goal
from sb3_blocks.evaluation.suite import load_model, policy_for

torch.set_num_threads(1)
E2 = "FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1"
env = gym.make(E2)
model = load_model(sys.argv[1])
policy = policy_for(model, env.observation_space)


def q(obs):
    t, _ = policy.obs_to_tensor(obs)
    with torch.no_grad():
        a = policy.actor(t, deterministic=True)
        return min(float(x) for x in policy.critic(t, a))


def scripted(obs, phase):
    b, g = split_goal(obs["achieved_goal"])
    target = b[0].copy()
    if phase == 0:
        target[2] += 0.08
    d = np.clip((target - g) * 10, -1, 1)
    return np.r_[d, 1.0]


for seed in range(1000, 1006):
    res = {}
    for mode in ("policy", "scripted"):
        obs, _ = env.reset(seed=seed)
        qs = []
        phase = 0
        for _ in range(25):
            qs.append(q(obs))
            if mode == "policy":
                a, _ = policy.predict(obs, deterministic=True)
            else:
                b, g = split_goal(obs["achieved_goal"])
                if phase == 0 and np.linalg.norm((b[0] + [0, 0, 0.08]) - g) < 0.02:
                    phase = 1
                a = scripted(obs, phase)
            obs, *_ = env.step(a)
        b, g = split_goal(obs["achieved_goal"])
        res[mode] = (qs[0], qs[8], qs[16], qs[24], float(np.linalg.norm(g - b[0])))
    print(
        seed,
        " ".join(
            f"{m}: Q0={r[0]:.1f} Q8={r[1]:.1f} Q16={r[2]:.1f} Q24={r[3]:.1f} d={r[4]:.2f}" for m, r in res.items()
        ),
    )
