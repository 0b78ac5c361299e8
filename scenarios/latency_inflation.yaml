# Latency inflation: the LLM provider gets 1.5x slower.
# Question: how much task success and time do we lose, and which strategy degrades more
# gracefully? (Paper appendix: a learned policy loses < 2.5 TSR points at 1.5x while its
# reasoning frequency falls.) Strategies are tuned at 1.0x and deployed unchanged at 1.5x.
name: latency_inflation
description: >
  Delivery task with the calibrated latency model at 1.0x and at 1.5x (every call 50% slower),
  with a 30 s wall-clock deadline so that time lost to thinking can cost the task.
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
  - name: latency_1.0x
  - name: latency_1.5x
    set:
      llm.latency.inflation: 1.5
evaluation:
  seeds: 5
  episodes: 200
  reference: always
