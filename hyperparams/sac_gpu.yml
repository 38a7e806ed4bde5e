# Seed 000, Table 3 as written, for a machine with a GPU and >= 14 CPU cores:
#   python -m sb3_blocks.train -conf hyperparams/sac_gpu.yml --device cuda
# 13 parallel envs (the paper's 13 workers, SubprocVecEnv), batch 2048, buffer 1e6,
# gamma 0.99, learning rate 1e-3, HER 0.8 relabelled (future, k = 4), target entropy -4.
default:
  n_timesteps: !!float 2e6
  policy: GraphPolicy
  n_envs: 13
  learning_rate: !!float 1e-3
  buffer_size: 1000000
  batch_size: 2048
  gamma: 0.99
  learning_starts: 13000
  train_freq: 1
  gradient_steps: 4
  ent_coef: auto
  target_entropy: auto
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(n_sampled_goal=4, goal_selection_strategy='future')"
  policy_kwargs: "dict(net_arch=[64, 64, 64])"
