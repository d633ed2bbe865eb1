# python -m nav.evaluate  —  the SPEC §6 evaluation protocol (see nav/evaluate.py).
#   python -m nav.evaluate agent=bba scenario=s1
#   python -m nav.evaluate checkpoint=outputs/<run dir> scenario=s3
# Loaded through Hydra's ConfigStore (not searched in configs/), so agent= and scenario= are plain values here,
# not the training config groups: scenario may be a name (s1 s2 s3 s4 extra) or a path to a user MJCF file.
agent: bba                # bba, or ignored when checkpoint is set (the agent comes from the checkpoint)
checkpoint: null          # run dir (checkpoints/final.pt, else last.pt) or a .pt file
scenario: s1              # evaluation scenario; may differ from the training scenario (paper Table II)
seed: 0                   # seeds the env's noise knobs and torch; the report's seed comes from the checkpoint
device: cpu               # policy + env device
out_dir: null             # results (and Hydra's .hydra/) go here; default outputs/eval/<date>/<time>_<agent>_<scenario>

eval:
  trials_per_target: 25   # 4 targets x 25 = 100 trials (paper); 3 -> the 12-trial variant (Table II / real robot)
  record: true            # write eval.rrd (rerun recording) beside the results
  record_lidar: per_target  # lidar rays in eval.rrd for: all | per_target (first trial of each target) | none

bba:                      # options of the behaviour-based baseline (nav/bba.py, SPEC §5)
  threshold: 0.54         # a sector is blocked when its min range is below this (m)
  repeat_last: true       # SPEC §5 rule (F or FR blocked, FL clear -> repeat last command); false = whole wall-follow table

env:                      # env knobs (nav.envs.make_env); null = the checkpoint's training value, else the env default
  max_steps: null         # control steps per trial (500, SPEC §6)
  goal_radius: null       # c_d (m)
  collision_range: null   # c_o (m)
  v_range: null           # [v_lo, v_hi] m/s of the action scaling
  w_max: null             # angular bound: w_range = [-w_max, w_max] rad/s (the training config's spelling)
  w_range: null           # or [w_lo, w_hi] rad/s directly
  range_noise_std: null   # Gaussian lidar noise (m): makes the 25 trials of a target differ
  beam_dropout: null      # probability a beam returns max range
  action_delay: null      # control steps between command and actuation
  velocity_scale: null    # e.g. 0.8 as the authors' real robot

hydra:
  run:
    dir: ${nav_run_dir:${out_dir},outputs/eval/${now:%Y-%m-%d}/${now:%H-%M-%S}_${nav_who:${agent},${checkpoint}}_${nav_label:${scenario}}}
  sweep:
    dir: multirun/eval/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${nav_label:${scenario}}
  job:
    chdir: false
