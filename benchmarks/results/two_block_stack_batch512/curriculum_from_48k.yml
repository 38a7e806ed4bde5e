# As curriculum.yml, at learning_rate 1e-4 (the run from 48,338 on) and, to go on past its 90k pass, threshold 0.97.
# Run P2B5 (seventeenth session): models/two_block_stack's weights with P1FS2LM's 2-block replay
# buffer (144.6k steps), on in the 2-block stage at batch 512 (threshold 0.95 so that it goes on).
threshold: 0.97
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 2 blocks, stack True, standard starts in 9/10
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.1, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    hyperparams: {learning_rate: 0.0001}
