# The default curriculum: seed 000's (section 6.3, as written in seed000.yml) changed where it
# did not get past one block on this 2-core CPU, into the path that did (issue 13; runs P1,
# P1F, P1FS, P1FS2, P1FS2L in BENCHMARKS.md):
#     python -m sb3_blocks.train -f RUNS --save-freq 10000 -n 3000000 --keep-checkpoints 3
# Stages are counted from 0 by --start-stage; the comments below number them 1..8.
# What changed from seed 000, and why:
# * One replay buffer all the way.  Every stage is padded to a fixed number of block slots
#   (env_kwargs max_blocks: 2 for the 1- and 2-block stages, 3 and 4 later), so
#   keep_replay_buffer carries the buffer into each next stage, re-padded where the slots
#   grow (sb3_blocks/training/slots.py).  Seed 000 starts each N on a fresh buffer; here
#   every move of the one-block model into a 2-block stage on a new buffer lost the
#   one-block skill within ~10k updates (tenth session), and with the first stage's buffer
#   it stayed (0.94-0.98 on one block; twelfth session).  A padded stage costs its
#   max_blocks per step, not its N.
# * Stage 1 (1 block) uses Block1Only, the incremental reward without the gripper-away +1:
#   with that term HER's relabelled goals (mostly "the block stays where it is") pay for
#   moving the gripper away, and two first-stage runs learned to drive it off the table.
#   It trains at train_freq 2 (one gradient step per two env steps): run P1 passed it from
#   random weights at 200k env steps in ~1.2 core-hours (0.86 +- 0.01 on 300 fresh episodes),
#   run RF at train_freq 1 at 230k in ~2.  The later stages train at sac.yml's 1 (P1 at 2
#   stayed at 0.00-0.07 in the 2-block stage where its fork at 1, P1F, reached 0.11-0.16).
# * Seed 000's 2-block Simple-case and stack-False stages are replaced by two stack-True
#   stages.  Runs on the Simple case (one block already at its goal) flattened at ~0.6 and
#   stacked no tower from the standard start (run G: 0.01 of 300); a stack-False stage
#   (P1FF) raised grasps of block 0 but not towers.
#   - Stage 2 draws 1 or 2 blocks per episode (one-block rehearsal in about half), half of
#     them partly built (p_start_at_goal 0.5: some blocks start at their goals).  Its
#     threshold is the paper's 2-block stack-True env with the standard start; P1F
#     plateaued there at 0.11-0.16, so the stage ends after 150k env steps (max_steps;
#     P1F ran 156.5k).
#   - Stage 3 has 2 blocks in every episode and the standard start in nine tenths
#     (p_start_at_goal 0.1).  P1FS (a quarter partly built) rose from 0.16 to 0.41-0.54 in
#     170k env steps; its fork with a tenth (P1FS2) led it by ~0.05 throughout.
# * The reward of the multi-block stages stays seed 000's incremental one (stack True:
#   pays per block at its goal), with gripper_away: false (no +1 for moving away, for the
#   reason of stage 1) and supported_only: true (a block counts only when the blocks under
#   it are placed: without it, a run held block 1 in the air at its goal, which paid as
#   much as the base block; ninth session).  help_next_block: the in-gripper and near-block
#   starts of sac.yml (env_kwargs p_start_in_gripper, p_start_near_block) take a block that
#   can be placed next rather than any free block.
# * learning_rate 3e-4 instead of sac.yml's 1e-3 (Table 3) from stage 3 on: at 1e-3 the
#   2-block evaluations swung by +-0.1 around 0.3-0.7; at 3e-4 P1FS2 and P1FS rose to
#   0.76-0.84, reproduced from their weights on a new VM (P1FS2L, P1FSL), and P1FS2L passed
#   stage 3 at 240k: models/two_block_stack, 0.89 +- 0.02 of 300 fresh standard starts.
#   1e-4 on top (at batch 256, no buffer) gave nothing measurable (P1FSL).
# * Stage 4 goes on with stage 3's env at batch_size 512 and learning_rate 1e-4, until 0.95
#   (its own threshold) or 100k env steps.  Run P2B5 (seventeenth session) did this from
#   models/two_block_stack with stage 3's replay buffer carried in: 3e-4 to 48k, then 1e-4;
#   its 78k checkpoint is models/two_block_stack_v2, 0.92 +- 0.01 of 900 fresh standard
#   starts (0.89 before), and it passed 0.95 on 100 at 90k.  The stage runs at 1e-4
#   throughout, which P2B5 did not; at 3e-4 its evaluations stayed level (0.86-0.92).  At
#   the curriculum's 0.9 the stage would end at its first evaluation (it starts at ~0.9).
#   The buffer, batch 512 and 1e-4 came together in that one run: which of them matters is
#   not separated.
# * The threshold is evaluated on 100 episodes, not 20: near 0.9 the standard error of 20
#   is ~0.07 (the first stage once passed at 0.94 on 100 by luck, ~0.86-0.91 on fresh
#   episodes).  100 two-block episodes plus the checkpoint add ~21 s to the ~330-400 s of
#   the 10k training steps between evaluations here, ~5-6%.
# * An evaluation that reaches the threshold is confirmed on 200 more episodes, and the stage
#   passes only on all 300 (confirm_episodes, fortieth session): in the thirty-ninth
#   session two 3-block polishing stages passed one evaluation of 100 at 0.91 with a true
#   ~0.86 (measured on 1,200 fresh starts afterwards); a 0.86 policy reaches 0.9 on 100
#   in about one evaluation in six, on 300 in about one in forty.  The confirmation costs
#   nothing at the evaluations below the threshold; at one that reaches it, 200 more
#   episodes: ~95 s of 3-block episodes on one core (300 take ~72 s per 150 on each of two
#   cores in benchmarks/placement_by_block.py), against the ~500-550 s of the 10k 3-block
#   training steps between two evaluations (~19 steps/s on one thread).
# What this file has not done: run end to end in one run.  The pass came from forks of one
# run (P1 -> P1F at 100k of stage 2 -> P1FS at 156.5k -> P1FS2 at 60k of stage 3 at
# p_start_at_goal 0.25 -> P1FS2L from 100k, at 3e-4 from there; before that stage 3 ran at
# 1e-3; stage 4 ran as P2B5, from the 2-block model).  Stages 5-8 (3 and 4 blocks, stack
# False then stack True, as seed 000 goes on) were written with the standard start in three
# quarters and learning rate 3e-4; stage 6 has since become the best 3-block line's
# (below).  No run has passed stage 5 or 6: from models/two_block_stack on an empty buffer
# (sixteenth session), stage 5 stayed at 0.00-0.02 over 40k env steps (P1FS2L3), and
# stage 6 at 0.00-0.04 over 60k, having lost the grasp from the table (P1FS2L3T); in
# one run the buffer carries into them, which is how the 2-block stage kept the first
# stage's skill.  With a carried 2-block buffer (run P2B3, seventeenth session: a
# 1-to-3-block stage with partial stacks before stage 6, as
# stage 2 is before stage 3) the grasp stays and 3-block towers begin (0.04-0.15); it has
# not passed.  Straight into stage 6 from models/two_block_stack_v2 with its buffer (run
# P2V3T, eighteenth and nineteenth sessions): 0.17 of 100 fresh standard starts at 200k
# env steps, its evaluations at 0.1-0.2 throughout.  Branched at 148.6k into stage 6 with
# p_start_at_goal 0.6 (P2V3S): 0.22-0.23 of the same 100 starts after 138k-167k more,
# with block 0 kept in place more often.  That is one run, about a standard error ahead,
# and not passed, so this file keeps 0.25.  A higher target entropy (-2, P2V3E): no gain.
# Starts with the fingers closed on the top placed block (p_start_holding_top 0.5, P2V3H):
# level.  From P2V3H's checkpoint at gamma 0.98 instead of sac.yml's 0.95 (P2V3G, twentieth
# session): 0.23-0.35 of the same 100 starts over 131k env steps, the best 3-block run, but
# one run and not passed, and its switch came with 5,000 critic-only updates, which a stage
# change does not give.  A stage can now set it (hyperparams: {gamma: 0.98}).
# Stage 6 is now the stage of the best-measured 3-block line (thirtieth session; it was
# P2V3T's, above), not a passed one: run P2V3GMX (twenty-fifth session), whose checkpoints'
# mean (benchmarks/results/three_block_mix_averaged) builds 3-block towers in 0.56 of 300
# fresh standard starts and 2-block towers in 0.90 of 100, where P2V3T's stage got 0.17 of
# 100.  What it adds to P2V3T's, each measured in BENCHMARKS.md's twentieth to twenty-fifth
# sessions: gamma 0.98 (0.95 makes letting go of a placed block to fetch the next worth
# 1.5-4 of a Q of ~-20); 2-block episodes in the mix (2to3Blocks, padded to 3 slots: the
# 3-block-only control lost the 2-block skill and fell to 0.20-0.26); partial stacks in
# 6/10 (p_start_at_goal 0.6) and, among the partial starts, the top placed block in the
# fingers in half (p_start_holding_top) or the open gripper above the tower in half
# (p_start_above_tower), where the policies held on or hovered; held_penalty 0.5 (a held
# tower level counts half misplaced while the tower is unfinished: failures with a block
# held 0.26 -> 0.10).  Its figures are of a moving average of the weights (train
# --ema-horizon 15000; this file sets no ema_horizon, so the earlier stages evaluate the
# weights as they passed).  The line came through branches (P2V3T -> P2V3S -> P2V3H ->
# P2V3G -> P2V3GP -> P2V3GU5 -> P2V3GAT -> P2V3GMX), not this stage from stage 5.  Since
# held_penalty reads each transition's info, sb3_blocks.train stores infos in the replay
# buffer (copy_info_dict) from the run's first step on, the first stage's too (a larger
# checkpoint; the relabelled rewards of the earlier stages do not change).
# Stages 7-8 have never run.
threshold: 0.9
eval_episodes: 100
confirm_episodes: 200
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
  - name: 2 blocks, stack True, standard starts in 9/10
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.1, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    hyperparams: {learning_rate: 0.0003}
  - name: 2 blocks, stack True, batch 512 at 1e-4
    env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.1, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    hyperparams: {batch_size: 512, learning_rate: 0.0001}
    threshold: 0.95
    max_steps: 100000
  - name: 3 blocks, stack False, standard starts in 3/4
    env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.25, gripper_away: false, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003}
  - name: 2 or 3 blocks, stack True, block 0 at its goal in 3/10, top placed block held in half
    env: FetchBlockConstruction_2to3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.6, p_start_holding_top: 0.5, gripper_away: false, supported_only: true, help_next_block: true, held_penalty: 0.5, p_start_above_tower: 0.5}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
    hyperparams: {learning_rate: 0.0003, gamma: 0.98}
  - name: 4 blocks, stack False, standard starts in 3/4
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 4, p_start_at_goal: 0.25, gripper_away: false, help_next_block: true}
    eval_env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 4}
    hyperparams: {learning_rate: 0.0003}
  - name: 4 blocks, stack True, standard starts in 3/4
    env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 4, p_start_at_goal: 0.25, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_4Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 4}
    hyperparams: {learning_rate: 0.0003}
