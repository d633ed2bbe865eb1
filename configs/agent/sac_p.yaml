# @package _global_
# SAC-P: SAC with prioritized replay (paper Table I). The agent is the same; only the replay changes.
defaults:
  - /agent/sac@agent
  - _self_
agent:
  name: sac_p
replay:
  prioritized: true
