# Abstract structured navigation (paper Table "Main results", right half).
# Question: on a procedurally generated 9x9 grid with obstacles, where a greedy executor gets stuck, how close
# to Full Reasoning's success does each strategy get, and at what reasoning cost?
# Reasoning cost is in abstract units (5-20 per call by role and level; 40 tokens per unit),
# with a 50-100 unit episode budget, as in the paper's appendix.
name: abstract_navigation
description: >
  Structured navigation: reach the far corner of a 9x9 grid with ~28% obstacles; the greedy
  executor walks into dead ends, a plan gives a shortest path. Budget 50-100 units per episode.
task:
  kind: structured_navigation
  horizon: 50
reasoning:
  plan_horizon: 8   # a plan is a path: it guides more moves than a delivery plan
llm:
  tokens: {model: units, tokens_per_unit: 40}
budget:
  tokens: [2000, 4000]
reward:
  lam_tokens: 0.5   # token cost: 0.5 x (tokens / episode budget)
  t_ref_s: 30.0     # time cost: lam x (seconds / 30)
policies:
  - kind: always
  - kind: never
  - kind: fixed
    k: [3]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: stage_rule   # one action per stage, tuned on validation seeds
evaluation:
  seeds: 5
  episodes: 200
  reference: always
