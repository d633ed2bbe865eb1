# Prioritized replay (Schaul et al. 2016): TensorDictPrioritizedReplayBuffer, priority = per-sample loss ("td_error").
defaults:
  - uniform
  - _self_
prioritized: true
