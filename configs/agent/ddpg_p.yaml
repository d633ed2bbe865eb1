# @package _global_
# DDPG-P: DDPG with prioritized replay (paper Table I). The agent is the same; only the replay changes.
defaults:
  - /agent/ddpg@agent
  - _self_
agent:
  name: ddpg_p
replay:
  prioritized: true
