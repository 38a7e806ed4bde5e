# Experimental (issue 13): seed000.yml's stages, with the incremental reward of the 2+ block
# training envs paying no "gripper away" +1 (env_kwargs gripper_away: false).  The first
# stage's Block1Only reward has no such term already; this extends the same change to the
# later stages: under HER's relabelled goals (mostly "every block stays where it is") the +1
# rewards keeping the gripper away from every block.  Evaluation envs are the paper's
# (success does not depend on the reward).
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
stages:
  - name: 1 block, stack False
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, Simple case
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase_Simple-v1
    env_kwargs: {gripper_away: false}
  - name: 2 blocks, stack False
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {gripper_away: false}
  - name: 2 blocks, stack True
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {gripper_away: false}
  - name: 3 blocks, stack False
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {gripper_away: false}
  - name: 3 blocks, stack True
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {gripper_away: false}
  - name: 4 blocks, stack False
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {gripper_away: false}
  - name: 4 blocks, stack True
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {gripper_away: false}
