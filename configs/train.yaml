# python -m nav.train  —  one training run (Hydra). Every group is one experiment axis.
# Sweep: python -m nav.train -m agent=ddpg,sac,pddrl,pdsrl,ddpg_p,sac_p,pddrl_p,pdsrl_p scenario=s1,s2,s3,s4 seed=0,1,2
defaults:
  - scenario: s1          # s1 s2 s3 s4 extra (sets the frame budget); scenario.name=/path/to/my.xml for a user MJCF
  - replay: uniform       # uniform | prioritized (the *_p agents switch it to prioritized)
  - agent: pdsrl_p        # ddpg sac pddrl pdsrl ddpg_p sac_p pddrl_p pdsrl_p
  - collector: default
  - optim: default
  - logger: csv           # csv | tensorboard | rerun | none
  - _self_

seed: 0                   # seeds the learner, each worker (seed + worker index) and the evaluation agent
device: auto              # learner device: auto (cuda when present) | cpu | cuda; collection always runs on CPU
resume: null              # path to a run dir (or its checkpoints/last.pt): continue that run to its total_frames

env:                      # the simulated robot (SPEC §1): paper noise on, other realism knobs off; passed to nav.envs.make_env
  max_steps: 500          # control steps before truncation (0.2 s each)
  goal_radius: 0.25       # c_d, paper (authors' code: 0.35)
  collision_range: 0.12   # c_o, paper (authors' code: 0.18)
  w_max: 1.0              # angular speed bound (rad/s); authors' code 1.0, paper prints 0.1
  range_noise_std: 0.01   # Gaussian lidar noise (m): the paper's simulator (Gazebo TurtleBot3 Burger LDS-01 plugin, SPEC §1); 0 = noise-free
  beam_dropout: 0.0       # probability a beam returns max range
  action_delay: 0         # control steps between command and actuation
  velocity_scale: 1.0     # the authors scale actions by 0.8 on the real robot
  goal_clearance: 0.3     # training goals are drawn >= this far (m) from obstacles and walls (SPEC §2); the S1 targets sit 0.35 m from two walls
  after_goal: stay        # next episode after a goal: stay (new goal from where the robot stands, as in the TurtleBot3
                          # DRL envs) | start (back to the start pose). Collisions/time-outs always restart at the start
                          # pose; evaluation trials always start there. stay: S1 eval 0 % -> 100 % (README)

eval:                     # the paper's fifth agent: deterministic policy on the 4 fixed targets, never writes to replay
  every_frames: 5000      # evaluate every this many collected frames (0 disables periodic evaluation)
  trials_per_target: 5    # periodic evaluation: 4 targets x 5 = 20 trials (the lidar noise makes trials differ)
  final_trials_per_target: 25   # the final evaluation at the end of training (paper protocol: 4 x 25 = 100)
  background: true        # run periodic evaluations in a background thread, off the learner's critical path

checkpoint:
  every_frames: 5000      # write checkpoints/last.pt (atomically) every this many frames
  save_replay: true       # include the replay buffer in last.pt so a resumed run loses nothing (~30 MB at 100k)

log_every_frames: 1000    # write a metrics.csv row / logger scalars every this many frames
progress: true            # tqdm progress bar

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${agent.name}_${hydra:runtime.choices.scenario}_s${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${agent.name}_${hydra:runtime.choices.scenario}_s${seed}
  job:
    chdir: false
