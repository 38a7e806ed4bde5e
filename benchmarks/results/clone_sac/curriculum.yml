# R runs (fiftieth session): SAC on top of a script clone (python -m sb3_blocks.imitate), one stage: 3-block towers
# (stack True), the trainer's default starts (sac.yml's p_start_in_gripper 0.3, p_start_near_block 0.4, else standard),
# evaluated on standard starts.  The run starts with the clone's weights (-i) and the clone's scripted episodes as its
# replay buffer (--replay-buffer, imitate's --replay-buffer), so that the critics learn on many layouts and the
# teacher term (teacher: script:funnel) keeps acting on the script's states as well as the run's own.
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
confirm_episodes: 200
keep_replay_buffer: true
stages:
  - name: 3 blocks, stack True
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
