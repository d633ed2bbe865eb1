# python -m nav.train  —  one training run (Hydra). Every group is one experiment axis.
# Sweep: python -m nav.train -m agent=ddpg,sac,pddrl,pdsrl,ddpg_p,sac_p,pddrl_p,pdsrl_p scenario=s1,s2,s3,s4 seed=0,1,2
defaults:
  - scenario: s1          # s1 s2 s3 s4 extra (sets the frame budget); scenario.name=/path/to/my.xml for a user MJCF
  - replay: uniform       # uniform | prioritized (the *_p agents switch it to prioritized)
  - agent: pdsrl_p        # ddpg sac pddrl pdsrl ddpg_p sac_p pddrl_p pdsrl_p
  - collector: default
  - optim: default
  - logger: csv           # csv | tensorboard | rerun | none
  - env: paper            # paper | authors (the authors' code's goal / collision radii, 0.35 / 0.18 m)
  - _self_
  - setup: authors_fixed  # paper (the paper's printed settings) | authors (how the authors' code trained: docs/setups.md) | authors_fixed (authors without its two bugs)

seed: 0                   # seeds the learner, each worker (seed + worker index) and the evaluation agent
device: auto              # learner device: auto (cuda when present) | cpu | cuda; collection always runs on CPU
resume: null              # path to a run dir (or its checkpoints/last.pt): continue that run to its total_frames

eval:                     # the paper's fifth agent: deterministic policy on the 4 fixed targets, never writes to replay
  every_frames: 5000      # evaluate every this many collected frames (0 disables periodic evaluation)
  trials_per_target: 5    # periodic evaluation: 4 targets x 5 = 20 trials (the lidar noise makes trials differ)
  final_trials_per_target: 25   # the final evaluation at the end of training (paper protocol: 4 x 25 = 100)
  final_sampled: true     # SAC and PDSRL: also run the final protocol with the policy's sampled actions (eval_final_sample/; Table I stays deterministic, report sampled.md)
  background: true        # run periodic evaluations in a background thread, off the learner's critical path
  actor: online           # online | target: which actor the evaluations run (target: the Polyak-averaged one the authors' evaluation agent ran)
  final_both_actors: false  # the final evaluation also runs the other actor (eval_final_<actor>/, summary final_eval_<actor>)
  final_best: false       # ... and the best periodic snapshot (eval_policies/best.pt: the paper's one hand-picked snapshot) in eval_final_best/
  keep_policies: best     # none | best | all: keep the weights each periodic evaluation tested in eval_policies/ (best.pt = highest success; all: + frames_<N>.pt), to replay a gap between it and the final evaluation (nav.checkpoint.EvalPolicyKeeper)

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
