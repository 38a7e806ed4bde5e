# Experimental (issue 13): skip the Simple-case and stack-False stages of seed000.yml and train
# each tower size directly, with seed 000 section 7.2.2's "partial stacks" start in half of
# the training episodes: with probability p_start_at_goal, 1..N-1 blocks start at their goals
# (a tower built bottom-up), so the agent often only has to put the next block on top.
# The evaluation env of every stage is the paper's env for it with the standard start (no help).
# The shipped sac.yml start helpers (in gripper 0.3, near a block 0.4) apply as well.
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
stages:
  - name: 1 block, stack False
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, stack True, partial stacks
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5}
  - name: 3 blocks, stack True, partial stacks
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5}
  - name: 4 blocks, stack True, partial stacks
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5}
