algo: sac
env: null
curriculum:
  stages:
  - env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    name: 1 block, stack False (padded)
    env_kwargs:
      p_start_in_gripper: 0.3
      p_start_near_block: 0.4
      max_blocks: 2
    eval_env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs:
      max_blocks: 2
    hyperparams:
      learning_rate: 0.001
    max_steps: null
    threshold: null
    env_wrapper: null
  - env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    name: 2 blocks, stack True, standard starts in 9/10
    env_kwargs:
      p_start_in_gripper: 0.3
      p_start_near_block: 0.4
      max_blocks: 2
      p_start_at_goal: 0.1
      gripper_away: false
      supported_only: true
      help_next_block: true
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs:
      max_blocks: 2
    hyperparams:
      learning_rate: 0.001
    max_steps: null
    threshold: null
    env_wrapper: null
  - env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    name: 3 blocks, stack False, standard starts in 3/4
    env_kwargs:
      p_start_in_gripper: 0.3
      p_start_near_block: 0.4
      max_blocks: 3
      p_start_at_goal: 0.25
      gripper_away: false
      help_next_block: true
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs:
      max_blocks: 3
    hyperparams:
      learning_rate: 0.001
    max_steps: null
    threshold: null
    env_wrapper: null
  - env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    name: 3 blocks, stack True, standard starts
    env_kwargs:
      p_start_in_gripper: 0.3
      p_start_near_block: 0.4
      max_blocks: 3
      gripper_away: false
      supported_only: true
      held_penalty: 0.5
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs:
      max_blocks: 3
    hyperparams:
      learning_rate: 0.001
    max_steps: null
    threshold: null
    env_wrapper:
    - sb3_blocks.envs.wrappers.ScriptedTakeover:
        probability: 0.5
        stall_steps: 10
        noise: 0.1
        funnel: true
  threshold: 0.9
  eval_episodes: 100
  eval_freq: 20000
  keep_replay_buffer: true
  ema_horizon: 10000.0
  confirm_episodes: 200
conf_file: /work/main/hyperparams/sac.yml
hyperparams:
  n_timesteps: 300000.0
  policy: GraphPolicy
  learning_rate: 0.001
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98
  tau: 0.05
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.03
  target_entropy: auto
  replay_buffer_class: stable_baselines3.common.buffers.DictReplayBuffer
  replay_buffer_kwargs: {}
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
  warmup_actions: policy
  critic_warmup_steps: 0
  teacher: script:funnel
  teacher_coef: 1.0
  teacher_steps: 0
  teacher_warmup_steps: 3000000
n_timesteps: 3000000
n_envs: 1
seed: 303
device: auto
env_kwargs:
  p_start_in_gripper: 0.3
  p_start_near_block: 0.4
eval_env_kwargs: {}
save_freq: 5000
keep_checkpoints: 3
trained_agent: null
replay_buffer: null
distill_steps: 0
distill_lr: 0.001
start_stage: 3
