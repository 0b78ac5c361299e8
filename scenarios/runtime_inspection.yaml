# Runtime evaluation, inspection: the paper's ALFRED runtime table, inspection task.
# Question: with calibrated LLM latency in the loop, how much success does each strategy
# buy per second and per token, and does the best rule stay the best when the provider gets
# 3x slower? Thinking has a price here: a 16 s deadline, time and tokens in the reward, and a
# budget drawn per episode between 0.35x and 1x of Full Reasoning's unconstrained spend.
name: runtime_inspection
description: >
  Inspection of 3-5 items (every verdict must be right; wrong verdicts are invisible) with a
  16 s deadline. An LLM call
  is a time to first token (lognormal, mean 0.3 s) plus 1.6 ms per completion token: a
  512-token call averages 380 tokens and 0.81 s (the paper's calibration), a 256-token call
  288 tokens and 0.67 s. Budget 2000-6600 tokens per episode. Conditions: the calibrated
  provider, and the same provider 3x slower.
task:
  kind: inspection
  horizon: 50
  deadline_s: 16
budget:
  tokens: [2000, 6600]   # 0.3x-1x of Full Reasoning's unconstrained spend (6,600 tokens)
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
  t_ref_s: 30.0     # time cost: lam x (seconds / 30)
observation:
  include_latency: true   # recent service times over latency_ref_s
  include_load: true      # the endpoint's queue, the time left
policies:
  - kind: always
  - kind: never
  - kind: fixed
    k: [1, 2, 3, 5]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: stage_rule        # one action per stage, tuned on validation seeds
  - kind: constrained_ppo   # C_max: RARRL's own episode cost
  - kind: ppo               # RARRL, trained once on train seeds and cached
conditions:
  - name: nominal
  - name: slow_3x
    set:
      llm.latency.inflation: 3.0
# 1,000 test episodes per condition: a 3-point paired TSR difference near 90% at the paired
# correlation seen between the baselines here (0.15-0.6) needs 550-1,500 (docs/metrics.md,
# "How many episodes"; was 5 x 50).
evaluation:
  seeds: 10
  episodes: 100
  reference: always
