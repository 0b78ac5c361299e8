# Fleet contention: several robots share one LLM endpoint with a few concurrent slots.
# Question: at what fleet size does queueing delay make thinking not worth it? Queue wait
# emerges from the policies' own thinking; compare TSR, episode time, throughput (tasks per
# hour) and queue wait p50/p95 per strategy. Sweep it with analysis/whatif_latency.py or
# `rarrl-des sweep` over llm.latency.mean_s x llm.concurrency x fleet.robots.
name: fleet_contention
description: >
  Eight delivery robots, each with its own task and 8000-token budget, share one endpoint
  with 2 concurrent slots (FIFO) and the calibrated latency (mean 0.82 s, p95 1.34 s); a 30 s
  deadline per robot makes waiting in the queue cost success.
task:
  kind: delivery
  horizon: 50
  deadline_s: 30
budget:
  tokens: 8000
llm:
  concurrency: 2
  discipline: fifo
  latency: {dist: lognormal, mean_s: 0.82, p95_s: 1.34}
fleet:
  robots: 8
reward:
  lam_tokens: 0.5
  t_ref_s: 30.0
observation:
  include_latency: true   # recent service times and queue waits over latency_ref_s
  include_load: true      # the endpoint's queue at the decision, the time left
policies:
  - kind: never
  - kind: always
  - kind: fixed
    k: [3, 5]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: stage_rule   # one action per stage, tuned on validation seeds
evaluation:
  seeds: 3
  episodes: 50
  validation_episodes: 30
  reference: always
