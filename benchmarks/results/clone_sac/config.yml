algo: sac
env: null
curriculum:
  stages:
  - env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    name: 3 blocks, stack True
    env_kwargs:
      p_start_in_gripper: 0.3
      p_start_near_block: 0.4
      max_blocks: 3
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs:
      max_blocks: 3
    hyperparams: {}
    max_steps: null
    threshold: null
    env_wrapper: null
  threshold: 0.9
  eval_episodes: 100
  eval_freq: 10000
  keep_replay_buffer: true
  ema_horizon: 15000.0
  confirm_episodes: 200
conf_file: /work/main/hyperparams/sac.yml
hyperparams:
  n_timesteps: 300000.0
  policy: GraphPolicy
  learning_rate: 0.0001
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98
  tau: 0.05
  learning_starts: 0
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.03
  target_entropy: auto
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: dict(n_sampled_goal=4, goal_selection_strategy='future')
  policy_kwargs:
    net_arch:
    - 128
    - 128
    - 128
    features_extractor_kwargs:
      embed_dim: 128
      normalize_input: true
      residual: true
  env_kwargs:
    p_start_in_gripper: 0.3
    p_start_near_block: 0.4
  warmup_actions: policy
  teacher: script:funnel
  teacher_coef: 5.0
  teacher_steps: 3000000
  teacher_warmup_steps: 10000
n_timesteps: 1000000
n_envs: 1
seed: 501
device: auto
env_kwargs:
  p_start_in_gripper: 0.3
  p_start_near_block: 0.4
eval_env_kwargs: {}
save_freq: 10000
keep_checkpoints: 2
trained_agent: /work/runs/C10/model.zip
replay_buffer: /work/runs/C10/demos.pkl
distill_steps: 0
distill_lr: 0.001
start_stage: 0
