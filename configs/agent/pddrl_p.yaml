# @package _global_
# PDDRL-P: PDDRL with prioritized replay (paper Table I). The agent is the same; only the replay changes.
defaults:
  - /agent/pddrl@agent
  - _self_
agent:
  name: pddrl_p
replay:
  prioritized: true
