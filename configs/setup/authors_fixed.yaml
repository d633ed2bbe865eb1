# @package _global_
# setup=authors with the authors' two bugs fixed and every other difference kept (docs/setups.md): the same as
# `setup=authors agent.bootstrap=gamma_n env.goal_rejection=true`, the `fixed` cells of experiments/setup_study.py.
defaults:
  - authors
setup:
  name: authors_fixed
  # d: 5-step returns bootstrapped with gamma^5 in every algorithm (their DDPG and DSAC used gamma)
  bootstrap_by_algo: {ddpg: gamma_n, pddrl: gamma_n, sac: gamma_n, pdsrl: gamma_n}
env:
  goal_rejection: true       # b: training goals 0.3 m clear of walls and obstacles and outside the goal radius of the start
