# Uniform replay (DDPG, SAC, PDDRL, PDSRL): TensorDictReplayBuffer over LazyTensorStorage.
prioritized: false
size: 100000              # transitions kept (authors' code)
alpha: 0.6                # PER exponent (used only when prioritized)
beta: 0.4                 # PER importance-sampling exponent at the start, annealed linearly to beta_end
beta_end: 1.0
eps: 1.0e-4               # added to |td_error| so no transition gets zero priority
weighted_losses: critic   # which losses the PER importance weights scale: critic (Schaul et al. 2016, D4PG;
                          # the default) | all (actor, alpha and pre-tanh terms too: an ablation,
                          # experiments/FINDINGS.md "SAC-P on S3")
