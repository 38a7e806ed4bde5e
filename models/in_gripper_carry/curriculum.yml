threshold: null
eval_episodes: 20
eval_freq: 2000
stages:
  - name: in gripper
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {p_start_in_gripper: 1.0}
    eval_env_kwargs: {p_start_in_gripper: 1.0}
