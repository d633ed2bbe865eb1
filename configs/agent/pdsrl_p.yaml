# @package _global_
# PDSRL-P: PDSRL with prioritized replay (paper Table I). The agent is the same; only the replay changes.
defaults:
  - /agent/pdsrl@agent
  - _self_
agent:
  name: pdsrl_p
replay:
  prioritized: true
