# Seed 000 section 5.4, diversified batching: no stages; every episode draws its number of
# blocks from 1..3 (padded to 3 slots) and the agent is evaluated on stacking 3 blocks.
threshold: 0.9
eval_episodes: 20
eval_freq: 20000
stages:
  - name: 1 to 3 blocks, stack True
    env: FetchBlockConstruction_1to3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase_3Maxblocks-v1
