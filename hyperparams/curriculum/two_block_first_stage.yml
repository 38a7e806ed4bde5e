# Experimental (issue 13): the first stage trained among two blocks, then 2-block stacking
# from partial stacks, in one run whose replay buffer carries over.
# * Every stage is padded to 2 block slots (env_kwargs max_blocks: 2, training and evaluation
#   envs alike), so the stages share one observation space and keep_replay_buffer keeps the
#   first stage's data.  Every 2-block stage so far began with an empty buffer, and lost the
#   one-block skill within ~10k updates (BENCHMARKS.md, tenth session).
# * Stage 1 draws 1 or 2 blocks per episode and rewards block 0 alone (Block1Only), with the
#   in-gripper and near-block starts on block 0 (help_next_block): with two nodes from the
#   first step, the attention and the pooling learn which block to act on (with one block
#   their softmax is over one node and they never get a gradient).  Its threshold is the
#   paper's first-stage env, one block, standard start.
# * Stage 2 is partial_stacks_supported_next.yml's 2-block stage.
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 1 or 2 blocks, block 0 rewarded
    env: FetchBlockConstruction_1to2Blocks_Block1OnlyReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {help_next_block: true}
    eval_env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, stack True, partial stacks
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
