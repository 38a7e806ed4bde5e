# P8B (thirty-second session): a polishing stage from three_block_soup_cross_round (0.80 / 0.78 of fresh standard
# starts): the stage-3 mix (2 or 3 blocks, partial stacks in 6/10, the top block held in half, scripted releases in
# half) trains on starts the evaluation never shows; the soup reaches 0.8 of standard starts, so here every episode is
# a standard 3-block start (no partial stacks, no held or near starts, no scripted takeover), with the mix's reward
# (gripper_away false, supported_only, held_penalty 0.5) and learning rate 0.0003. What finished the 2-block stage
# (P2B5) was this: more standard starts, 1e-4. The stage index stays 3 (--start-stage 3).
# P2V3GMXLH (twenty-ninth session): as P2V3GMXL, but the wrapper holds on itself first: in half the episodes, from the
# first step a block is held at its goal with another misplaced, the fingers stay closed without motion for 10 steps, then
# open for 3 and rise for 3 (ReleaseTakeover hold_steps 1, scripted_hold 10), up to twice per episode, so that the buffer
# holds what holding on leads to as well as what a release does.
# P2V3GMX (twenty-fifth session): P2V3GAT's stage with 2-block episodes in the mix: the training env draws 2 or 3 blocks
# per episode (2to3Blocks, padded to 3 slots), so that 2-block towers (which two_block_stack_v2 builds without hovering)
# stay in the data; the evaluation env is still the standard 3-block one. From P2V3GAT at 41,370 (no buffer: refilled).
# P2V3GAT (twenty-fourth session): P2V3GU5's stage with p_start_above_tower 0.5 (the gripper starts open 10-25 cm above
# the top placed block in half the partial starts that draw no other gripper start), from P2V3GU5 at 123,822 with its buffer.
# P2V3GU5 (twenty-third session): as P2V3GH5 (P2V3GP's start on P2V3GC's first 150k transitions), with held_penalty 0.5
# under the rule of commit 72a2f83: a held level at its goal counts 0.5 misplaced only while another block is misplaced.
# P2V3GP (twenty-first session): P2V3G's curriculum with evaluations every 20k (the first 150k steps only collect).
# Run P2V3G (issue 13, twentieth session): P2V3H's curriculum unchanged; the run's gamma 0.95 -> 0.98
# (-params gamma:0.98), branched from P2V3H at 34,021 with its buffer. Why: with 0.95 the gain of
# letting go of a placed block to fetch the next (~30-50 steps later) is worth 1.5-4 of a Q of ~-20.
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
      - zero_velocities.ZeroVelocities: {}
