"""Builders shared by the model tests: tiny SAC + HER models, real observations, padding,
block permutations."""

from __future__ import annotations

import copy

import numpy as np
import torch
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.utils import ConstantSchedule

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import GraphSACPolicy

#: A graph policy small enough for CPU tests (``policy_kwargs``).
TINY = dict(
    net_arch=[16],
    features_extractor_kwargs=dict(embed_dim=16, n_rounds=2, heads=4),
)
HER_KWARGS = dict(n_sampled_goal=4, goal_selection_strategy="future")


def _her_model(cls=SAC, policy=GraphSACPolicy, n_blocks: int = 2, **kwargs):
    """A tiny SAC + HER model on an ``n_blocks`` env (``kwargs`` override the algorithm's)."""
    env = TimeLimit(FetchBlockConstructionEnv(n_blocks=n_blocks), 50 * n_blocks)
    # A copy: SB3 adds keys (use_sde) to the policy_kwargs it is given, and these dicts are shared.
    settings = dict(
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=HER_KWARGS,
        learning_starts=50 * n_blocks + 10,
        batch_size=32,
        buffer_size=1000,
        seed=0,
        device="cpu",
    )
    settings.update(kwargs, policy_kwargs=copy.deepcopy(kwargs.get("policy_kwargs", TINY)))
    return cls(policy, env, **settings)


def _policy(env, **kwargs) -> GraphSACPolicy:
    return GraphSACPolicy(env.observation_space, env.action_space, ConstantSchedule(3e-4), **kwargs)


def _observations(env, n: int = 4, seed: int = 0):
    """A batch of real observations: resets followed by a few random steps (non-zero velocities)."""
    rng = np.random.default_rng(seed)
    batch = []
    for k in range(n):
        obs, _ = env.reset(seed=seed + k)
        for _ in range(3):
            obs, *_ = env.step(rng.uniform(-1, 1, 4))
        batch.append(obs)
    return {key: torch.as_tensor(np.stack([o[key] for o in batch]), dtype=torch.float32) for key in batch[0]}


def _unpad(padded, n_blocks: int):
    """The unpadded observation of the same state as a padded one."""
    return {
        "observation": padded["observation"][:, : 10 + 15 * n_blocks],
        "achieved_goal": torch.cat([padded["achieved_goal"][:, : 3 * n_blocks], padded["achieved_goal"][:, -3:]], 1),
        "desired_goal": torch.cat([padded["desired_goal"][:, : 3 * n_blocks], padded["desired_goal"][:, -3:]], 1),
    }


def _permute_blocks(obs, idx: torch.Tensor):
    """The same states with the blocks (and their goals) listed in the order ``idx``."""
    b, n = obs["observation"].shape[0], len(idx)
    blocks = obs["observation"][:, 10:].reshape(b, n, 15)[:, idx].reshape(b, 15 * n)
    out = {"observation": torch.cat([obs["observation"][:, :10], blocks], 1)}
    for key in ("achieved_goal", "desired_goal"):
        goals = obs[key][:, : 3 * n].reshape(b, n, 3)[:, idx].reshape(b, 3 * n)
        out[key] = torch.cat([goals, obs[key][:, 3 * n :]], 1)
    return out


def _outputs(policy: GraphSACPolicy, obs, actions):
    with torch.no_grad():
        return policy.actor(obs, deterministic=True), policy.critic(obs, actions)


def _assert_every_parameter_gets_a_gradient(policy: GraphSACPolicy, obs) -> None:
    """A critic loss and an actor loss as in SAC.train reach every parameter (batch of 4)."""
    # Critic loss (as SAC.train): every critic parameter.
    actions = torch.rand(4, 4) * 2 - 1
    critic_loss = sum(((q - torch.randn(4, 1)) ** 2).mean() for q in policy.critic(obs, actions))
    critic_loss.backward()
    for name, param in policy.critic.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, f"critic parameter {name} got no gradient"
    # Actor loss (as SAC.train): every actor parameter.
    actions_pi, log_prob = policy.actor.action_log_prob(obs)
    q_pi = torch.cat(policy.critic(obs, actions_pi), dim=1).min(dim=1, keepdim=True).values
    (0.1 * log_prob.reshape(-1, 1) - q_pi).mean().backward()
    for name, param in policy.actor.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, f"actor parameter {name} got no gradient"


def random_mask(batch: int, n: int, seed: int = 0) -> torch.Tensor:
    """A ``(batch, n)`` bool mask of real nodes, at least the first one real in every sample."""
    generator = torch.Generator().manual_seed(seed)
    mask = torch.rand(batch, n, generator=generator) > 0.4
    mask[:, 0] = True  # at least one real block per sample
    return mask
