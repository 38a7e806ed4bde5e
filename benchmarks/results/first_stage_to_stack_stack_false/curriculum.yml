# Run P1FF (issue 13, thirteenth session): P1F's model and buffer into seed 000's
# 2Blocks_False_Stack stage before stack True.  With stack False the two goals are
# independent (block 0's on the table or in the air, block 1's on the table elsewhere), so
# grasping either block from the table pays; under stack True only block 0 can be placed
# first, and P1F's grasp of block 0 beside block 1 stayed at 0.07-0.10.
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 1 block, stack False (padded)
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 1 or 2 blocks, stack False
    env: FetchBlockConstruction_1to2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 1 or 2 blocks, stack True, partial stacks
    env: FetchBlockConstruction_1to2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
