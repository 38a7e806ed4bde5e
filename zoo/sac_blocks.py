"""rl-zoo3 hyperparameters: SAC + HER with our graph policy on the FetchBlockConstruction envs.

Usage (rl-zoo3 >= 2.3, from the repository root)::

    python -m rl_zoo3.train --algo sac --gym-packages sb3_blocks -conf zoo/sac_blocks.py \\
      --env FetchBlockConstruction_1Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1

The values are those of ``hyperparams/sac.yml``'s ``default`` entry (tests/tuning/test_zoo.py
keeps the two in step), written as rl-zoo3 wants them:

* ``policy`` is a dotted path: rl-zoo3 imports a policy given as ``package.module.Class``;
  our ``GraphPolicy`` alias belongs to ``sb3_blocks.models.GraphSAC``, which rl-zoo3 does not
  use, and YAML strings are evaluated in rl-zoo3's own namespace, which lacks our classes;
* ``monitor_kwargs`` adds ``is_success`` to the monitor files: rl-zoo3 does that by itself
  only for gym's old robotics entry points and panda-gym;
* ``env_kwargs`` (``p_start_in_gripper=0.3, p_start_near_block=0.4``) reaches the training env; rl-zoo3 gives its
  evaluation env the config's ``env_kwargs`` only when ``--env-kwargs`` is on the command
  line, so evaluation episodes start without the block in the gripper (as in
  ``python -m sb3_blocks.train``).

rl-zoo3 runs this file with ``exec`` (no ``__file__``, no package context): it imports only
installed modules.  Its ``-optimize`` mode replaces ``policy_kwargs`` with its own and drops
the graph extractor: tune with ``python -m sb3_blocks.tune`` instead, whose
``best_hyperparams.yml`` is an entry for ``hyperparams/sac.yml``.
"""

from stable_baselines3 import HerReplayBuffer

import sb3_blocks  # noqa: F401  (registers the env ids, as --gym-packages sb3_blocks does)

_graph_sac = dict(
    n_timesteps=300_000,
    policy="sb3_blocks.models.GraphSACPolicy",
    learning_rate=1e-3,
    buffer_size=300_000,
    batch_size=256,
    gamma=0.95,
    tau=0.05,
    learning_starts=1000,
    train_freq=1,
    gradient_steps=1,
    ent_coef="auto",
    target_entropy="auto",
    replay_buffer_class=HerReplayBuffer,
    replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
    # the graph network: GraphSACPolicy's defaults (Table 2) with input normalisation and
    # residual rounds, as in hyperparams/sac.yml
    policy_kwargs=dict(
        net_arch=[64, 64, 64],
        optimizer_kwargs=dict(fused=True),
        features_extractor_kwargs=dict(normalize_input=True, residual=True),
    ),
    env_kwargs=dict(p_start_in_gripper=0.3, p_start_near_block=0.4),
    monitor_kwargs=dict(info_keywords=("is_success",)),
)

#: rl-zoo3 reads this name: env id -> hyperparameters; ``default`` serves every other id.
hyperparams = {"default": _graph_sac}
