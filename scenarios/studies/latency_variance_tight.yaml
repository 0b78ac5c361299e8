# Latency variance with a tight deadline (analysis/latency_robustness.py, second sweep).
# Question: as scenarios/latency_variance.yaml, but with a 15 s wall-clock deadline instead of
# 30 s, so that time spent thinking and slow tails of the latency distributions can cost the
# task. In this model latency affects success only through a deadline (outcomes do not
# depend on durations), and with 30 s a delivery episode (median about 7 s) rarely hits it.
name: latency_variance_tight
description: >
  Delivery task with a tight 15 s deadline; the coefficient of variation of both the
  executor's action durations and the LLM service time is scaled at constant means.
task:
  kind: delivery
  horizon: 50
  deadline_s: 15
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
  - kind: stage_rule   # one action per stage, tuned on validation seeds
  - kind: ppo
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
