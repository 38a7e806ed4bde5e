# Experimental (issue 13): partial_stacks.yml (each tower size trained directly, with 1..N-1
# blocks already stacked at their goals in half of the training episodes) with the
# incremental reward of the 2+ block training envs paying no "gripper away" +1
# (env_kwargs gripper_away: false; see no_gripper_away.yml for why).  The evaluation env of
# every stage is the paper's env for it with the standard start (no help).
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
stages:
  - name: 1 block, stack False
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, stack True, partial stacks
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false}
  - name: 3 blocks, stack True, partial stacks
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false}
  - name: 4 blocks, stack True, partial stacks
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false}
