# P2V3G3P (twenty-first session): P2V3G3's curriculum with evaluations every 20k (the first 150k steps only collect).
# Run P2V3G3 (issue 13, twentieth session): P2V3G's curriculum (gamma 0.98 from -params) with the
# 3-block stage's training env at distance_threshold 0.03 instead of 0.05 (the evaluation env keeps
# 0.05), branched from P2V3G at 70,000 with its buffer. Why: P2V3G fails from "block 0 placed, block
# 1 in the gripper" (0.55 of 20) by holding block 1 2-4 cm off its goal: within 5 cm it pays as
# placed, and it is never let go; its successes place block 1 within ~2 cm.
threshold: 0.9
eval_episodes: 100
eval_freq: 20000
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
  - name: 3 blocks, stack True, partial stacks in 6/10, top placed block held in half, placed within 3 cm
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.6, p_start_holding_top: 0.5, gripper_away: false, supported_only: true, help_next_block: true, distance_threshold: 0.03}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
