# Budget shock: halfway through a shift the remaining token budget is cut by half.
# Question: which orchestration strategy adapts? Strategies that spend tokens freely run
# dry after the shock and lose more success than they do without it; compare TSR and the
# reasoning rate before and after the shock time (paper Table "Robustness to budget shock").
name: budget_shock
description: >
  Delivery task (3 candidate regions) with the calibrated GPT-4o-mini latency (mean 0.82 s,
  p95 1.34 s) and a 4000-token episode budget. In the "shock" condition the remaining budget
  is cut by 50% at a time drawn uniformly in [2, 6] s; "no_shock" is the same episodes without it.
task:
  kind: delivery
  horizon: 50
budget:
  tokens: 4000
llm:
  latency: {dist: lognormal, mean_s: 0.82, p95_s: 1.34}
reward:
  lam_tokens: 0.5   # token cost: 0.5 x (tokens / episode budget)
  t_ref_s: 30.0     # time cost: lam x (seconds / 30)
policies:
  - kind: never
  - kind: always
  - kind: fixed
    k: [3, 5]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: constrained_ppo   # C_max: RARRL's own episode cost
  - kind: ppo               # RARRL, trained once on train seeds and cached
conditions:
  - name: no_shock
  - name: shock
    set:
      budget.shocks: [{fraction: 0.5, window_s: [2.0, 6.0]}]
evaluation:
  seeds: 5
  episodes: 200
  reference: always
