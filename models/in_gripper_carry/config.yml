algo: sac
env: null
curriculum:
  stages:
  - env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    name: in gripper
    env_kwargs:
      p_start_in_gripper: 1.0
    eval_env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs:
      p_start_in_gripper: 1.0
  threshold: null
  eval_episodes: 20
  eval_freq: 2000
  keep_replay_buffer: true
conf_file: /work/main/hyperparams/sac.yml
hyperparams:
  n_timesteps: 300000.0
  policy: GraphPolicy
  learning_rate: 0.001
  buffer_size: 300000
  batch_size: 256
  gamma: 0.95
  tau: 0.05
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  target_entropy: auto
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: dict(n_sampled_goal=4, goal_selection_strategy='future')
  policy_kwargs:
    net_arch:
    - 64
    - 64
    - 64
    optimizer_kwargs:
      fused: true
    features_extractor_kwargs:
      normalize_input: true
  env_kwargs: {}
n_timesteps: 12000
n_envs: 1
seed: 0
device: auto
env_kwargs: {}
eval_env_kwargs: {}
save_freq: 0
keep_checkpoints: 2
