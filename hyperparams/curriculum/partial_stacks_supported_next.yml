# Experimental (issue 13): partial_stacks_supported.yml with the in-gripper and near-block
# starts of the training envs taking a block that can be placed next (env_kwargs
# help_next_block: true): block 0 when nothing is placed, the block on top of the partial
# stack otherwise.  With any free block (the default), half of the helped starts with
# nothing placed hold or hover over a block that cannot be placed yet.
# The evaluation env of every stage is the paper's env for it with the standard start.
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
stages:
  - name: 1 block, stack False
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, stack True, partial stacks
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
  - name: 3 blocks, stack True, partial stacks
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
  - name: 4 blocks, stack True, partial stacks
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
