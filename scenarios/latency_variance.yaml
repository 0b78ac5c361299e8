# Latency variance: execution and reasoning latency become more variable at the same mean.
# Question: as the spread of action durations and LLM latency grows (CV x1, x2, x3), how
# fast does each strategy's success fall? (Paper Figure "Robustness to latency uncertainty".)
# The 12 s deadline is what makes slow tails cost the task.
name: latency_variance
description: >
  Delivery task with a 12 s deadline; the coefficient of variation of both the executor's
  action durations and the LLM time to first token is scaled by 1, 2 and 3 at constant
  means. An LLM call is a time to first token (lognormal, mean 0.3 s) plus 1.6 ms per
  completion token: a 512-token call averages 380 tokens and 0.81 s (the paper's
  calibration), a 256-token call 288 tokens and 0.67 s. Budget 1200-3400 tokens per episode.
task:
  kind: delivery
  horizon: 50
  deadline_s: 12
budget:
  tokens: [1200, 3400]   # 0.35x-1x of Full Reasoning's unconstrained spend (3,400 tokens)
llm:
  latency:
    dist: lognormal      # time to first token
    mean_s: 0.3
    p95_s: 0.55
    token_linear: {tpot_s: 0.0016, mean_completion_tokens: 320}
  tokens:
    prompt_tokens: {planner: 60, verifier: 60}   # 380 tokens at the 512 cap, 288 at 256
reward:
  lam_tokens: 0.5   # token cost: 0.5 x (tokens / episode budget)
  t_ref_s: 12.0     # time cost: lam x (seconds / 12): a whole deadline costs 1 success
observation:
  include_latency: true   # recent service times over latency_ref_s
  include_load: true      # the endpoint's queue, the time left
training:
  # a learned entry trains on a grid of slower and more variable providers (5 x 5 worlds,
  # each episode draws one), so that a slow provider is both visible and familiar; an entry
  # with `randomize: {}` trains at the nominal latency only
  randomize: {llm.latency.inflation: [1, 3], llm.latency.cv_scale: [1, 3]}
policies:
  - kind: always
  - kind: never
  - kind: fixed
    k: [1, 2, 3, 5, 8]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: stage_rule   # one action per stage, tuned on validation seeds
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
