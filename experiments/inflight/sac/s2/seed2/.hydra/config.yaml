scenario:
  name: s2
  total_frames: 200000
replay:
  prioritized: false
  size: 100000
  alpha: 0.6
  beta: 0.4
  beta_end: 1.0
  eps: 0.0001
  weighted_losses: critic
agent:
  name: sac
  algo: sac
  obs_dim: 26
  hidden:
  - 256
  - 256
  - 256
  gamma: 0.99
  n_steps: 1
  bootstrap: gamma_n
  tau: 0.001
  final_layer_init: 0.003
  actor_init: default
  target_actor: false
  num_qvalue_nets: 2
  vmap_critics: true
  batched_critics: true
  loss_function: l2
  target_clip: null
  log_std_min: -5.0
  log_std_max: 2.0
  alpha_init: 1.0
  fixed_alpha: false
  min_alpha: null
  max_alpha: null
  target_entropy: null
  eval_action: median
collector:
  total_frames: ${scenario.total_frames}
  frames_per_batch: 400
  num_workers: 4
  envs_per_worker: 1
  init_random_frames: 1000
  learner_threads: 1
  start_method: forkserver
optim:
  lr: 0.0005
  lr_actor: ${optim.lr}
  lr_critic: ${optim.lr}
  lr_alpha: ${optim.lr}
  batch_size: 256
  utd_ratio: 1.0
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
  goal_radius: 0.25
  collision_range: 0.12
  v_range:
  - -0.12
  - 0.15
  w_max: 1.0
  action_map: affine
  no_hit_range: 3.5
  body_collision: true
  goal_rejection: true
  range_noise_std: 0.01
  beam_dropout: 0.0
  action_delay: 0
  velocity_scale: 1.0
  goal_clearance: 0.3
  after_goal: stay
seed: 2
device: auto
resume: null
eval:
  every_frames: 5000
  trials_per_target: 5
  final_trials_per_target: 25
  final_sampled: true
  background: true
  actor: online
  final_both_actors: false
  final_best: false
  keep_policies: best
checkpoint:
  every_frames: 5000
  save_replay: true
log_every_frames: 1000
progress: false
setup:
  name: paper
