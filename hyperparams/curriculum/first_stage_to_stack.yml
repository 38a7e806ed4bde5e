# Experimental (issue 13): from random weights through the paper's first stage into 2-block
# stacking, then 3 blocks, with one replay buffer all the way (runs P1, P1F, P1FS; BENCHMARKS.md):
#     python -m sb3_blocks.train --curriculum hyperparams/curriculum/first_stage_to_stack.yml \
#         -f RUNS --save-freq 10000 -n 3000000
# * Stages are counted from 1 here, from 0 by --start-stage.
# * Every stage is padded (env_kwargs max_blocks), so keep_replay_buffer carries the buffer
#   into each next stage: the 2-slot stages share one observation space, and the 3-slot
#   stages take the 2-slot buffer re-padded (sb3_blocks/training/slots.py).  Every transfer
#   from a one-block model so far began the 2-block stage with an empty buffer and lost the
#   one-block skill within ~10k updates (tenth session); with the first stage's buffer it
#   stays (0.94-0.98 on one block; twelfth session).
# * Stage 1 is the paper's first stage, padded, at train_freq 2 (one gradient step per two
#   env steps); the later stages train at sac.yml's 1.  Run P1 passed stage 1 at 2 in 200k
#   env steps and 1.16 core-hours, run RF at 1 in 230k and ~2 core-hours; in the 2-block
#   stage P1's fork at 1 (P1F) reached 0.11-0.16 where P1 at 2 stayed at 0.00-0.07.
# * Stage 2 draws 1 or 2 blocks per episode (one-block rehearsal in about half of them)
#   under the stack-True incremental reward with partial_stacks_supported_next.yml's starts;
#   its threshold is the paper's 2-block stack-True env, standard start.  With one block,
#   p_start_at_goal starts the block at its goal (an episode that teaches to leave it there).
#   Only a quarter of its episodes start with both blocks off their goals, and there run P1F
#   plateaued at 0.11-0.16: so it ends after 150k env steps (max_steps; P1F ran 156.5k).
# * Stage 3 is that start in three quarters of the episodes (2 blocks in every one,
#   p_start_at_goal 0.25): run P1FS, P1F's fork at 156.5k, rose from 0.16 to 0.41-0.54 on
#   the curriculum's evaluations within 170k env steps (0.50 on 100 fresh standard starts
#   at 149k, one seed).  Stages 2 and 3 have not yet run in one run from random weights.
#   It trains at learning_rate 3e-4 instead of sac.yml's 1e-3: P1FS and its fork P1FS2 rose
#   from ~0.5-0.7 to 0.76-0.84 on the evaluations within ~70k env steps of that change,
#   where at 1e-3 they swung by +-0.1 around ~0.5-0.7 (fourteenth session, one seed each).
# * Stages 4 and 5 go on to 3 blocks as seed 000 section 6.3 does (stack False, then stack
#   True), 3 blocks in every episode with stage 3's share of standard starts and its
#   learning rate.  Not yet run: no model has passed stage 3.
# * Starting from a trained one-block model instead (-i, with -params
#   critic_warmup_steps:10000 so that the loaded policy collects the first buffer) only slowed
#   the loss of its skill (run T3: 0.74 -> 0.32 on one block over 90k updates).
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 1 block, stack False (padded)
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    hyperparams: {train_freq: 2}
  - name: 1 or 2 blocks, stack True, partial stacks
    env: FetchBlockConstruction_1to2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    max_steps: 150000
  - name: 2 blocks, stack True, standard starts in 3/4
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.25, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    hyperparams: {learning_rate: 0.0003}
  - name: 3 blocks, stack False, standard starts in 3/4
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.25, gripper_away: false, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
  - name: 3 blocks, stack True, standard starts in 3/4
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.25, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
