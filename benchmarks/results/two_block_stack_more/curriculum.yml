# Run P1FS2LM (issue 13, sixteenth session): models/two_block_stack (P1FS2L's 2-block stage
# model, passed at 240k with 0.93 on 100 evaluation episodes, 0.89 +- 0.02 on 300 fresh)
# trained on in the same 2-block stage, same starts and learning rate, on a new machine (no
# replay buffer). The threshold is raised to 0.95 so that the stage does not end on its first
# evaluation; its checkpoints are measured on 300 fresh standard starts instead.
threshold: 0.95
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 2 blocks, stack True, standard starts in 9/10
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.1, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    hyperparams: {learning_rate: 0.0003}
