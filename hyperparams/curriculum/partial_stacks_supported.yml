# Experimental (issue 13): partial_stacks_no_gripper_away.yml with the incremental reward
# counting a block as placed only when the blocks beneath its goal are placed
# (env_kwargs supported_only: true).  Without it, a block held in the air at its goal above
# an empty base pays as much as the base block placed: run PRN's policy, from the standard
# start, holds block 1 at its goal in 0.45 of the episodes and touches block 0 in 0.03.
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
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true}
  - name: 3 blocks, stack True, partial stacks
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true}
  - name: 4 blocks, stack True, partial stacks
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true}
