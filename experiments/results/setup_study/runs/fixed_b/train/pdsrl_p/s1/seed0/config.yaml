scenario:
  name: s1
  total_frames: 30000
replay:
  prioritized: true
  size: 100000
  alpha: 0.6
  beta: 0.4
  beta_end: 1.0
  eps: 0.0001
  weighted_losses: critic
agent:
  name: pdsrl_p
  algo: pdsrl
  obs_dim: 26
  hidden:
  - 256
  - 256
  gamma: 0.99
  n_steps: 5
  bootstrap: gamma_n
  tau: 0.001
  final_layer_init: null
  actor_init: authors
  target_actor: true
  next_action: target
  num_qvalue_nets: 2
  vmap_critics: true
  batched_critics: true
  variant: quantile
  num_quantiles: 51
  head: direct
  n_cos: 64
  kappa: 1.0
  target_min: elementwise
  target_clip: null
  tau_b: 0.005
  bound_xi: 3.0
  log_std_min: -5.0
  log_std_max: 2.0
  alpha_init: 1.0
  fixed_alpha: false
  min_alpha: null
  max_alpha: null
  target_entropy: null
  eval_action: median
collector:
  total_frames: ${nav.frames_for_updates:${scenario.total_frames},${optim.utd_ratio}}
  frames_per_batch: 400
  num_workers: 4
  envs_per_worker: 1
  init_random_frames: 0
  learner_threads: 1
  start_method: forkserver
optim:
  lr: 0.0005
  lr_actor: ${optim.lr}
  lr_critic: ${optim.lr}
  lr_alpha: ${optim.lr}
  batch_size: 256
  utd_ratio: 0.5
  eps: 1.0e-08
  weight_decay: 0.0
  grad_clip: null
  foreach: true
  fused: auto
  max_nonfinite_updates: 0
  precision: fp32
  compile: auto
  cudagraphs: false
logger:
  backend: csv
env:
  max_steps: 500
  goal_radius: 0.35
  collision_range: 0.18
  v_range:
  - -0.1
  - 0.12
  w_max: 1.5
  action_map: clip
  no_hit_range: 2.5
  body_collision: false
  goal_rejection: true
  range_noise_std: 0.01
  beam_dropout: 0.0
  action_delay: 0
  velocity_scale: 1.0
  goal_clearance: 0.3
  after_goal: stay
seed: 0
device: auto
resume: null
eval:
  every_frames: 5000
  trials_per_target: 5
  final_trials_per_target: 25
  final_sampled: true
  background: true
  actor: target
  final_both_actors: true
  final_best: ${nav.keeps_best:${eval.every_frames},${eval.keep_policies}}
  keep_policies: best
checkpoint:
  every_frames: 5000
  save_replay: true
log_every_frames: 1000
progress: false
setup:
  name: authors
  bootstrap_by_algo:
    ddpg: gamma
    pddrl: gamma_n
    sac: gamma_n
    pdsrl: gamma
