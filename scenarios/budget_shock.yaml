# Budget shock: early in the episode the remaining token budget is cut by half.
# Question: which orchestration strategy adapts? Strategies that spend tokens freely run
# dry after the shock and lose more success than they do without it; compare TSR and the
# reasoning rate before and after the shock time (paper Table "Robustness to budget shock").
name: budget_shock
description: >
  Delivery task (3 candidate regions), a 3000-token episode budget (0.9x of Full Reasoning's
  unconstrained spend). An LLM call is a time to first token (lognormal, mean 0.3 s) plus 1.6 ms per
  completion token: a 512-token call averages 380 tokens and 0.81 s (the paper's
  calibration), a 256-token call 288 tokens and 0.67 s. In the "shock" condition the remaining budget is cut by
  50% at a time drawn uniformly in [1, 3] s (a Full Reasoning episode lasts about 8 s);
  "no_shock" is the same episodes without it.
task:
  kind: delivery
  horizon: 50
budget:
  tokens: 3000   # 0.9x of Full Reasoning's unconstrained spend (3,400 tokens)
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
  t_ref_s: 12.0     # time cost: lam x (seconds / 12): 12 s cost 1 success
policies:
  - kind: never
  - kind: always
  - kind: fixed
    k: [1, 2, 3, 5]
  - kind: heuristic
    threshold: [0.2, 0.4, 0.6, 0.8]
  - kind: stage_rule        # one action per stage, tuned on validation seeds
  - kind: constrained_ppo   # C_max: RARRL's own episode cost
  - kind: ppo               # RARRL, trained once on train seeds and cached
conditions:
  - name: no_shock
  - name: shock
    set:
      budget.shocks: [{fraction: 0.5, window_s: [1.0, 3.0]}]
evaluation:
  seeds: 5
  episodes: 200
  reference: always
