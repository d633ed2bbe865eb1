# Run several sweep jobs side by side on one machine: python -m nav.train -m hydra/launcher=joblib_local ...
# Each run already uses collector.num_workers processes: keep n_jobs * (num_workers + 1) <= cores.
defaults:
  - joblib
n_jobs: 2
