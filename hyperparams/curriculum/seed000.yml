# Seed 000's curriculum as the paper lists it (section 6.3), kept for comparison; the default,
# paper.yml, is the path that got past one block here.  Incremental reward with the gripper-away
# term; a stage ends when the deterministic policy succeeds in >= 90% of the evaluation
# episodes.  One change: the first stage (1 block) uses Block1Only, i.e. the same reward
# without the gripper-away +1.  With that term, HER's relabelled goals (mostly "the block
# stays where it is", achieved by doing nothing) pay +1 for moving the gripper away; two
# first-stage runs here (70k and 90k steps) ended with a policy that drives the gripper
# off the table whatever the goal (BENCHMARKS.md).  Block1Only alone did not cure that;
# with it and hyperparams/sac.yml's input normalisation and start distribution, the first
# stage passed at 190k steps (models/first_stage/).  Stages are not padded: each N trains
# at its own cost and the graph policy (N-independent) moves to the next stage with its
# weights, target critics, optimizers and alpha, on a fresh replay buffer.  To carry the
# buffer over instead, pad every stage to one observation space with
# `env_kwargs: {max_blocks: 4}` (every stage then costs N = 4).
# A stage ends on 100 evaluation episodes, not 20: near 0.9 the standard error of 20 episodes
# is ~0.07, and the first stage passed at 0.94 on 100 by luck (~0.86-0.91 on fresh episodes).
# 100 episodes of the 2-block stages cost ~15 s of one core per evaluation, ~5% of the 10k
# training steps between evaluations (measured on the 2-core VM, 2026-12-15).
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
stages:
  - name: 1 block, stack False
    # Block1Only: for one block, the incremental reward without the gripper-away +1 (see above).
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, Simple case
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase_Simple-v1
  - name: 2 blocks, stack False
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, stack True
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
  - name: 3 blocks, stack False
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 3 blocks, stack True
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
  - name: 4 blocks, stack False
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 4 blocks, stack True
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
