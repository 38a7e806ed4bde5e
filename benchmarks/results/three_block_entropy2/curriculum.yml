# Run P1FS2L (issue 13, fifteenth session): run P1FS2's 2-block stage (p_start_at_goal 0.1)
# continued from its committed 100k weights on a new machine (no replay buffer), at
# learning_rate 3e-4 instead of sac.yml's 1e-3, then the two 3-block stages with a quarter
# of the starts at the goal (stage 2's buffer carried, re-padded to 3 slots).
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 1 block, stack False (padded)
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, stack True, standard starts in 9/10
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.1, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    hyperparams: {learning_rate: 0.0003}
  - name: 3 blocks, stack False, standard starts in 3/4
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.25, gripper_away: false, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
  - name: 3 blocks, stack True, standard starts in 3/4
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.25, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
