# TQC + HER hyperparameters for the FetchBlockConstruction envs, in rl-zoo3's format
# (keyed by env id; an id without its own entry uses `default`).  Needs sb3-contrib.
#
# TQC + HER is what rl-zoo3 ships for the Fetch tasks (FetchPush / FetchPickAndPlace /
# FetchSlide in its tqc.yml: HER future strategy with 4 sampled goals, gamma 0.95,
# tau 0.05, learning rate 1e-3, ent_coef auto, n_critics 2).  Everything not named below is
# hyperparams/sac.yml's value, for the same reasons (see its comments), so that SAC and TQC
# compare on the same settings:
# * policy GraphPolicy resolves to sb3_blocks.models.GraphTQCPolicy: the actor of
#   GraphSACPolicy, and n_critics graph quantile critics with the action in every node.
# * n_quantiles 25, top_quantiles_to_drop_per_net 2, n_critics 2: sb3-contrib's documented
#   defaults (the TQC paper's values, and those of rl-zoo3's Fetch entries), written out here.
# * net_arch [64, 64, 64] with the full-width graph network and input normalisation, batch
#   256 and buffer 300000 instead of rl-zoo3's [512, 512, 512] / 2048 / 1e6: the 2-core CPU
#   budget of sac.yml.
# * target_entropy auto: -dim(A) = -4, as in sac.yml.
# * env_kwargs: sac.yml's smart initialisation (block in the gripper in 30% of the training
#   episodes, gripper above a block in 40% of the others; evaluation episodes: none).
default: &default
  n_timesteps: !!float 3e5
  policy: GraphPolicy
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  gamma: 0.95
  tau: 0.05
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  target_entropy: auto
  top_quantiles_to_drop_per_net: 2
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(n_sampled_goal=4, goal_selection_strategy='future')"
  policy_kwargs: "dict(net_arch=[64, 64, 64], n_quantiles=25, n_critics=2, optimizer_kwargs=dict(fused=True), features_extractor_kwargs=dict(normalize_input=True))"
  env_kwargs:
    p_start_in_gripper: 0.3
    p_start_near_block: 0.4
