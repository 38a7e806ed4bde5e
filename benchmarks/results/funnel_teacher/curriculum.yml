# F3 (forty-ninth session): the polishing curriculum (benchmarks/results/three_block_polish) with a scripted
# takeover on its last stage (the one F runs train, --start-stage 3): in half the episodes, once the reward has not
# risen for 10 steps, the funnel script (PickAndPlaceScript(funnel=True), motion noise 0.1) acts to the episode's
# end, so that a student imitating the script (teacher: script:funnel) sees the states of every phase (carrying,
# stacking) before it reaches them itself (DAgger's mixture of the teacher's and the student's actions).
threshold: 0.9
eval_episodes: 100
eval_freq: 20000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 1 block, stack False (padded)
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 2 blocks, stack True, standard starts in 9/10
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.1, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    hyperparams: {learning_rate: 0.0003}
  - name: 3 blocks, stack False, standard starts in 3/4
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.25, gripper_away: false, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
  - name: 3 blocks, stack True, standard starts
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, gripper_away: false, supported_only: true, held_penalty: 0.5}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
    env_wrapper:
      - sb3_blocks.envs.wrappers.ScriptedTakeover: {probability: 0.5, stall_steps: 10, noise: 0.1, funnel: true}
