# Runtime evaluation, navigation: the paper's ALFRED runtime table.
# Question: with calibrated LLM latency in the loop, how much success does each strategy
# buy per second and per token? Full Reasoning should beat No Reasoning clearly and cost
# far more LLM time; a good orchestrator gets close to Full at a fraction of the cost.
name: runtime_navigation
description: >
  Navigation along a route of simple and complex junctions (wrong branches cost detours) with the calibrated latency model
  (lognormal, mean 0.82 s, p95 1.34 s), 380 tokens per 512-token call, an 8000-token budget.
task:
  kind: navigation
  horizon: 50
budget:
  tokens: 8000
llm:
  latency: {dist: lognormal, mean_s: 0.82, p95_s: 1.34}
reward:
  lam_tokens: 0.5   # token cost: 0.5 x (tokens / episode budget)
  t_ref_s: 30.0     # time cost: lam x (seconds / 30)
policies:
  - kind: always
  - kind: never
  - kind: fixed
    k: [3, 5]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: constrained_ppo   # C_max: RARRL's own episode cost
  - kind: ppo               # RARRL, trained once on train seeds and cached
evaluation:
  seeds: 5
  episodes: 50
  reference: always
