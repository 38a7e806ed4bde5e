# models/two_block_stack_v2 (run P2B5, issue 13, seventeenth session): models/two_block_stack's
# weights and run P1FS2LM's 2-block replay buffer (144.6k transitions, not committed: 300 MB),
# on in the 2-block stack-True stage at batch 512 (threshold 0.95 so that the stage goes on).
# learning_rate 3e-4 for the first 48,338 env steps (this file), then 1e-4 (the run's config.yml
# edited, then --resume: config.yml here is the later one, config_before_48k.yml the earlier);
# the model is the checkpoint at 78,338.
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
