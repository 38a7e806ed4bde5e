# SAC + HER hyperparameters for the FetchBlockConstruction envs, in rl-zoo3's format
# (keyed by env id; an id without its own entry uses `default`).
#
# Derived from seed 000, Table 3, for a 2-core CPU (these defaults are what learns here);
# the paper's GPU setting is hyperparams/sac_gpu.yml.  Where SB3 differs from the paper:
# * HER "fraction of relabelled goals 0.8" is SB3's n_sampled_goal=4 with the "future"
#   strategy (4 relabelled per real goal: 4 / (4 + 1) = 0.8).
# * "SAC target entropy 4": SB3's target_entropy="auto" is -dim(A) = -4, the usual sign
#   convention for the same magnitude.
# * learning rate 1e-3 as in Table 3, for actor, critics and alpha alike (SB3 uses one); the
#   first stage learns at it.  From the 2-block standard-start stage on, paper.yml sets 3e-4
#   (a stage's `hyperparams`): at 1e-3 the 2-block evaluations swung by +-0.1 around
#   0.3-0.7, at 3e-4 two runs rose to 0.76-0.84 and one passed the stage (run P1FS2L,
#   models/two_block_stack; BENCHMARKS.md, fourteenth and fifteenth sessions).
# * batch 256 instead of 2048 and gamma 0.95 / tau 0.05 (rl-zoo3's Fetch values) instead of
#   0.99 / SB3's 0.005: on one CPU process a gradient step per env step at batch 2048 is
#   too slow, and the short first stages (50 steps per episode) learn faster with them.
# * the graph network is GraphSACPolicy's default (Table 2: embedding 64, 3 rounds, 4 heads
#   concatenated to 64 channels, LayerNorm, attention pooling, decoder [64, 64, 64]).  A
#   first-stage run with a 16-channel network (4 x 4) learned nothing in 70k steps
#   (BENCHMARKS.md), so the CPU entry keeps the full width.
# * input normalisation (features_extractor_kwargs normalize_input=True; Table 2 has none):
#   running mean / std of the node features, shared by the nodes.  Without it a run whose
#   episodes all start with the block in the gripper did not learn to carry it in 8k steps
#   (0.00 success); with it, 0.80 at 12k (BENCHMARKS.md, first stage).
# * fused Adam (optimizer_kwargs fused=True): one kernel per step instead of one per tensor.
# * residual rounds (features_extractor_kwargs residual=True; Table 2 has none): each round
#   adds its input to its output.  Without them both blocks of a 2-block observation got the
#   same embedding (to 1e-7), so the policy could not tell which block to move, and every
#   2-block run built on such a network stalled; with them the first stage learns as fast
#   (run RF: passed at 230k steps, models/first_stage_residual; BENCHMARKS.md, issue 13).
# * train_freq 1 (Table 3's one gradient step per env step) is kept, though the gradient
#   step is ~90% of a run's time on this CPU: with train_freq 2 (-params train_freq:2) the
#   first stage passed at 200k env steps in ~1.2 core-hours (run P1) against 230k and ~2
#   at 1 (run RF), but in the 2-block stage that followed, the fork at 1 (run P1F) reached
#   0.15 (0.04 at the next evaluation) in the core-hours in which P1 at 2 stayed at
#   0.00-0.05 (BENCHMARKS.md, twelfth session; one seed each), so 2 is not shown to be as
#   good where it matters.  hyperparams/curriculum/paper.yml (the default) trains its
#   first stage at 2 and the 2-block stages at 1 (a stage's `hyperparams`).
# * env_kwargs p_start_in_gripper=0.3: seed 000 section 7.2.2's smart initialisation, a
#   block in the gripper in 30% of the training episodes (evaluation episodes: none); and
#   p_start_near_block=0.4: in 40% of the others the open gripper starts just above a
#   block, so that grasps from the table happen early (ours, in the spirit of 7.2.2).
default: &default
  n_timesteps: !!float 3e5
  policy: GraphPolicy
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  gamma: 0.95
  tau: 0.05
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  target_entropy: auto
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(n_sampled_goal=4, goal_selection_strategy='future')"
  policy_kwargs: "dict(net_arch=[64, 64, 64], optimizer_kwargs=dict(fused=True), features_extractor_kwargs=dict(normalize_input=True, residual=True))"
  env_kwargs:
    p_start_in_gripper: 0.3
    p_start_near_block: 0.4
