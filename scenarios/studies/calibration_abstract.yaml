# The abstract, uncalibrated model of the delivery task (analysis/calibration_transfer.py).
# Question: a policy trained on an abstract cost model, before any calibration against runtime
# measurements, is deployed in the calibrated wall-clock world (scenarios/runtime_delivery.yaml):
# how well does the abstract model predict its success and token use there?
# Same task, executor, reward and observation as runtime_delivery.yaml; only the reasoning cost
# and latency model are abstract: costs in units (planner 5-10 / 10-20, verifier 5-8 / 8-15 by
# level, the paper's [5, 20]) at the default 40 tokens per unit, an episode budget of 50-100
# units (the paper's appendix), and a guessed LLM latency (exponential, mean 1 s per call).
name: calibration_abstract
description: >
  Delivery (3 candidate regions) in the abstract cost model: reasoning costs in units
  (40 tokens per unit, the uncalibrated default), a 50-100 unit budget, and an exponential
  LLM latency of mean 1 s per call.
task:
  kind: delivery
  horizon: 50
  deadline_s: 12    # as runtime_delivery.yaml
budget:
  tokens: [2000, 4000]
llm:
  latency: {dist: exponential, mean_s: 1.0}
  tokens: {model: units, tokens_per_unit: 40}
reward:
  lam_tokens: 0.5   # as runtime_delivery.yaml
  t_ref_s: 12.0
observation:        # as runtime_delivery.yaml (a policy trained here is deployed there)
  include_latency: true
  include_load: true
policies:
  - kind: always
  - kind: never
  - kind: fixed
    k: [3, 5]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: ppo
evaluation:
  seeds: 5
  episodes: 200
  reference: always
