# Seed 000's first stage alone (seed000.yml, unpadded), judged as in the first-stage benchmark:
# 1 block, stack False, until the deterministic policy succeeds in >= 90% of 100 episodes.
# Block1Only reward (no gripper-away +1): see seed000.yml.
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
stages:
  - name: 1 block, stack False
    # Block1Only: for one block, the incremental reward without the gripper-away +1 (see above).
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
