# Experimental (issue 13): a trained one-block model (e.g. models/first_stage_residual) carried
# into 2-block stacking with its replay buffer, in one run.
# * Every stage is padded to 2 block slots (env_kwargs max_blocks: 2), so the stages share one
#   observation space and keep_replay_buffer keeps stage 1's data in stage 2.  Every transfer
#   from the one-block model so far began the 2-block stage with an empty buffer and lost the
#   one-block skill within ~10k updates (BENCHMARKS.md, tenth session).
# * Stage 1 is the paper's first stage, padded.  Started with -i from a model that has it and
#   -params critic_warmup_steps:10000 (the actor and alpha stay as loaded for the first 10k
#   updates), the loaded policy collects until the first evaluation, which re-measures it,
#   so the 2-block stage starts with a buffer of one-block episodes of a policy that solves
#   them.  (Not learning_starts: SB3 collects with random actions until learning_starts.)
# * Stage 2 draws 1 or 2 blocks per episode (one-block rehearsal in about half of them) under
#   the stack-True incremental reward with partial_stacks_supported_next.yml's starts; its
#   threshold is the paper's 2-block stack-True env, standard start.  With one block,
#   p_start_at_goal starts the block at its goal (an episode that teaches to leave it there).
# * Stages 3 and 4 go on to 3 blocks as seed 000 section 6.3 does (stack False, then stack
#   True), 1 to 3 blocks per episode with the same starts.  They are padded to 3 slots; the
#   buffer of the 2-slot stages is re-padded to 3 at the advance (sb3_blocks/training/slots.py),
#   so it carries over as before.  Not yet run: no model has passed stage 2 (BENCHMARKS.md).
threshold: 0.9
eval_episodes: 100
eval_freq: 10000
keep_replay_buffer: true
env_kwargs: {max_blocks: 2}
stages:
  - name: 1 block, stack False (padded)
    env: FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
  - name: 1 or 2 blocks, stack True, partial stacks
    env: FetchBlockConstruction_1to2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
  - name: 1 to 3 blocks, stack False, partial stacks
    env: FetchBlockConstruction_1to3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.5, gripper_away: false, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
  - name: 1 to 3 blocks, stack True, partial stacks
    env: FetchBlockConstruction_1to3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    env_kwargs: {max_blocks: 3, p_start_at_goal: 0.5, gripper_away: false, supported_only: true, help_next_block: true}
    eval_env: FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    eval_env_kwargs: {max_blocks: 3}
