# Latency inflation: the LLM provider gets 1.5x and 3x slower.
# Question: how much task success and time do we lose, and which strategy degrades more
# gracefully? (Paper appendix: a learned policy loses < 2.5 TSR points at 1.5x while its
# reasoning frequency falls.) Strategies are tuned at 1.0x and deployed unchanged at 1.5x
# and 3x; the 12 s deadline makes the time spent thinking cost the task.
name: latency_inflation
description: >
  Delivery task with a 12 s deadline at 1.0x, 1.5x and 3x LLM latency (every call that much
  slower). An LLM call is a time to first token (lognormal, mean 0.3 s) plus 1.6 ms per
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
  - name: latency_1.0x
  - name: latency_1.5x
    set:
      llm.latency.inflation: 1.5
  - name: latency_3.0x
    set:
      llm.latency.inflation: 3.0
evaluation:
  seeds: 5
  episodes: 200
  reference: always
