# @package _global_
# How the paper's authors' code trained and tested (../shared/AUTHORS_CODE.md; docs/setups.md). One key per
# difference, so each can be switched back alone: e.g. `setup=authors env.action_map=affine`. Letters = the
# factor groups of experiments/setup_study.py.
setup:
  name: authors
  # d: the authors' DDPG and DSAC bootstrap their 5-step return with gamma, D4PG with gamma^5; their SAC learner
  # is not determinable, so SAC keeps the correct gamma^k
  bootstrap_by_algo: {ddpg: gamma, pddrl: gamma_n, sac: gamma_n, pdsrl: gamma}
env:
  goal_radius: 0.35          # a: goal / collision radii of their env
  collision_range: 0.18
  body_collision: false      # a: only the lidar detects a collision
  after_goal: start          # b: a goal ends the episode and the robot restarts from the spawn pose
  goal_rejection: false      # b: training goals uniform in the goal region, nothing rejected
  action_map: clip           # c: tanh output used as (v m/s, w rad/s), clipped; exploration noise in those units
  v_range: [-0.1, 0.12]
  w_max: 1.5
  no_hit_range: 2.5          # g: Inf -> max_range 2.5
agent:
  n_steps: 5                 # d: 5-step returns for every algorithm
  bootstrap: ${setup.bootstrap_by_algo.${agent.algo}}
  final_layer_init: null     # e: torch default init (their final_layer_init is never read)
  actor_init: authors        # e: SAC family: rlkit's TanhGaussianPolicy init, std ~ 1 at the start
  hidden: [256, 256]         # f: 2 hidden layers in their code (the paper says 3)
  target_actor: true         # i: the SAC family keeps a Polyak-averaged actor to evaluate
  next_action: target        # j: their DSAC draws bootstrap actions from the target policy (read by pdsrl only)
collector:
  init_random_frames: 0      # h: no random warm-up; learning starts at one batch (optim.batch_size)
  total_frames: ${nav.frames_for_updates:${scenario.total_frames},${optim.utd_ratio}}  # h: the paper's updates
optim:
  utd_ratio: 0.5             # h: about 2 transitions per update (S1: 60 000 frames = 30 000 updates)
eval:
  actor: target              # i: their evaluation agent runs the target actor
  final_both_actors: true    # i: the final evaluation also runs the online actor
  final_best: ${nav.keeps_best:${eval.every_frames},${eval.keep_policies}}  # i: and the best periodic snapshot
  # (they tested one hand-picked snapshot per cell), whenever periodic evaluations keep one
