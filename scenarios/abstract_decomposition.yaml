# Abstract task decomposition (paper Table "Main results", left half).
# Question: on a symbolic long-horizon task (5-8 sub-goals, routine or ambiguous), how close
# to Full Reasoning's success does each strategy get, and at what reasoning cost?
# Reasoning cost is in abstract units (5-20 per call by role and level; 40 tokens per unit),
# with a 50-100 unit episode budget, as in the paper's appendix.
name: abstract_decomposition
description: >
  Task decomposition: a goal of 5-8 sub-goals, 4 candidate sub-actions each; ambiguous
  sub-goals (40%) are where the unguided executor errs. Budget 50-100 units per episode.
task:
  kind: decomposition
  horizon: 50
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
