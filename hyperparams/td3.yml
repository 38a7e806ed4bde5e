# TD3 + HER hyperparameters for the FetchBlockConstruction envs, in rl-zoo3's format
# (keyed by env id; an id without its own entry uses `default`).
#
# Everything not named below is hyperparams/sac.yml's value, for the same reasons (see its
# comments): HER future strategy with 4 sampled goals, gamma 0.95, tau 0.05, learning rate
# 1e-3, batch 256, buffer 300000, net_arch [64, 64, 64] with the full-width graph network and
# input normalisation, and sac.yml's env_kwargs.
# * policy GraphPolicy resolves to sb3_blocks.models.GraphTD3Policy: a deterministic graph
#   actor and graph critics with the action in every node.
# * exploration: Gaussian action noise of std 0.1 on every action dimension, rl-zoo3's
#   `noise_type: normal` / `noise_std: 0.1` (its TD3 default for continuous control, as in
#   the TD3 paper).  This package's config loader has no noise_type / noise_std keys, so the
#   noise is written as an action_noise expression: sb3_blocks.models.normal_action_noise(0.1)
#   is SB3's NormalActionNoise(mean 0, sigma 0.1) over the 4 action dimensions.
# * policy_delay 2, target_policy_noise 0.2, target_noise_clip 0.5: SB3's (and the TD3
#   paper's) documented defaults, written out here.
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
  action_noise: "normal_action_noise(0.1)"
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(n_sampled_goal=4, goal_selection_strategy='future')"
  policy_kwargs: "dict(net_arch=[64, 64, 64], optimizer_kwargs=dict(fused=True), features_extractor_kwargs=dict(normalize_input=True))"
  env_kwargs:
    p_start_in_gripper: 0.3
    p_start_near_block: 0.4
