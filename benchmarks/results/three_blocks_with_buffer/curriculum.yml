# Run P2B3 (seventeenth session): models/two_block_stack's weights with P1FS2LM's 2-block replay
# buffer (144.6k steps, widened to 3 slots), into 3 blocks the way the 1 -> 2 move went (P1F):
# a mixed 1..3-block stage with partial stacks for 150k steps, then the 3-block stack-True stage.
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 3}
stages:
  - name: 1 to 3 blocks, stack True, partial stacks
    env: FetchBlockConstruction_1to3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
    max_steps: 150000
  - name: 3 blocks, stack True, standard starts in 3/4
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.25, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
