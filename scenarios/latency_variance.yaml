# Latency variance: execution and reasoning latency become more variable at the same mean.
# Question: as the spread of action durations and LLM latency grows (CV x1, x2, x3), how
# fast does each strategy's success fall? (Paper Figure "Robustness to latency uncertainty".)
name: latency_variance
description: >
  Delivery task with a 30 s deadline; the coefficient of variation of both the executor's
  action durations and the LLM service time is scaled by 1, 2 and 3 at constant means.
task:
  kind: delivery
  horizon: 50
  deadline_s: 30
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
conditions:
  - name: cv_x1
  - name: cv_x2
    set: {llm.latency.cv_scale: 2.0, robot.cv_scale: 2.0}
  - name: cv_x3
    set: {llm.latency.cv_scale: 3.0, robot.cv_scale: 3.0}
evaluation:
  seeds: 5
  episodes: 200
  reference: always
