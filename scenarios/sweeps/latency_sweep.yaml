# Latency sweep: four robots share one LLM endpoint under a 30 s deadline. How much task
# success, time and queueing does each baseline lose as the provider gets slower (latency
# inflation) and how much do extra concurrent slots buy back?
#   rarrl-des sweep scenarios/sweeps/latency_sweep.yaml --backend process --workers 2
# Output (runs/sweeps/latency_sweep/): sweep.csv with one row per cell x policy, and heat maps
# of TSR, time, tokens and queue wait over inflation x concurrency, one per policy.
name: latency_sweep
description: >
  runtime_delivery (its nominal condition: 0.81 s per level-2 call, 1200-3400 token budget)
  with four robots sharing one endpoint and a 30 s wall-clock deadline; the baselines only
  (no PPO training), the stage rule among them (the bar learning must clear).
  Grid: latency inflation 1x-3x by 1, 2 or 4 concurrent endpoint slots (12 cells).
base: ../runtime_delivery.yaml
set:
  conditions: []   # the grid sets the inflation; runtime_delivery's slow_3x would override it
  policies:
    - kind: never
    - kind: always
    - kind: fixed
      k: [3, 5]
    - kind: heuristic
      threshold: [0.2, 0.4, 0.6, 0.8]
    - kind: stage_rule   # one action per stage, tuned per cell on validation seeds
  fleet.robots: 4
  task.deadline_s: 30.0
  evaluation.seeds: 3
  evaluation.episodes: 20
  evaluation.validation_episodes: 20
grid:
  llm.latency.inflation: [1.0, 1.5, 2.0, 3.0]
  llm.concurrency: [1, 2, 4]
