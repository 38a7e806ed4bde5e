algo: sac
env: FetchBlockConstruction_1to2Blocks_Block1OnlyReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
curriculum:
  stages:
  - env: FetchBlockConstruction_1to2Blocks_Block1OnlyReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    name: FetchBlockConstruction_1to2Blocks_Block1OnlyReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs:
      p_start_in_gripper: 0.3
      p_start_near_block: 0.4
      help_next_block: true
    eval_env: FetchBlockConstruction_1to2Blocks_Block1OnlyReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {}
  threshold: null
  eval_episodes: 20
  eval_freq: 1000000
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
      residual: true
  env_kwargs:
    p_start_in_gripper: 0.3
    p_start_near_block: 0.4
n_timesteps: 3000000
n_envs: 1
seed: 0
device: auto
env_kwargs:
  p_start_in_gripper: 0.3
  p_start_near_block: 0.4
  help_next_block: true
eval_env_kwargs: {}
save_freq: 10000
keep_checkpoints: 2
trained_agent: null
start_stage: 0
