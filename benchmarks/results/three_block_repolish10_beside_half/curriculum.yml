# R10B (forty-first session): R10A's stage with partial towers in half the episodes (p_start_at_goal 0.5), twice
# R10A's dose of the next block beside the tower; the crowded quarter and the rest as R10A.
# R10A (forty-first session): R8A's stage with p_start_beside_tower 1.0: every partial tower (a quarter of the
# episodes) has the next block to place within 7 cm of the placed tower (1-2 cm from it), the state where crowded
# starts fail (fortieth session: after block 0, the gripper hovering above a 2-block tower with the last block against
# its base). p_start_crowded alone never drew it: it crowds only goals whose block is not placed.
# R8A (fortieth session): the polishing rounds plateau at 0.86-0.88 of fresh standard starts; their failures
# are the crowded starts (a table block within 7 cm of the base's goal: 0.56-0.89) and the hover after block 0
# (0.02-0.07). This member trains on those states: crowded layouts in a quarter (Q1B's dose), partial towers in a
# quarter (p_start_at_goal 0.25) with the gripper starting open above the tower in half of those (the state after a
# release, from which the next block is fetched); the rest are standard starts. Stage threshold 1.0: a member is not
# ended by one lucky evaluation of 100 (R6A, R6D passed at 0.91 with a true ~0.86); it is measured on fresh starts.
# Q1B (thirty-fourth session): the crowded polishing stage of P10A with p_start_crowded 0.25 instead of 0.5: P10A's
# moving average at 20k raised the crowded starts (0.54 -> 0.69 of seeds 4000-4299) and lowered the others (0.87 -> 0.82);
# a quarter is a smaller dose, so that the standard layouts keep most of the episodes.
# P10A / P10B (thirty-third session): the polishing stage of P8B (standard 3-block starts, the mix's reward, learning
# rate 0.0003) with p_start_crowded 0.5: in half the episodes the standard layout is redrawn until block 1 or 2 lies
# within 7 cm of the tower's base. About a fifth of standard starts are such layouts; the cross-round soup succeeds in
# 0.54 of them and 0.87 of the others (300 fresh starts, seeds 4000-4299): half its failures come from them.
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
  - name: 3 blocks, stack True, crowded in a quarter, partial towers beside the next block in half
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, gripper_away: false, supported_only: true, held_penalty: 0.5, p_start_crowded: 0.25,
                 p_start_at_goal: 0.5, p_start_above_tower: 0.5, p_start_beside_tower: 1.0}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    threshold: 1.0
    hyperparams: {learning_rate: 0.0003}
