# What decides whether to verify the pick? A global sensitivity study of runtime_delivery.
# Eight uncertain inputs (provider latency and its spread, endpoint slots, the episode
# budget's top, the deadline, how often a grasp fails and how often a failed grasp breaks the
# object, the token price in the reward); the outputs are the baselines' success, time and
# return, and two tuned decisions: the stage rule's action at the pick stage (tuned in every
# cell among ACT, plan and verify) and the fixed rule's best k.
#   rarrl-des sensitivity scenarios/sensitivity/runtime_delivery.yaml --backend process
# Output (runs/sensitivity/runtime_delivery-morris/): samples.parquet, indices.csv,
# morris.png, decisions.png, sensitivity.md. docs/sensitivity.md describes the result.
name: runtime_delivery
description: >
  runtime_delivery's nominal world (one robot, no background load) under eight uncertain
  inputs; baselines only (no PPO: nothing to train), every tuned rule tuned in each cell on
  its own validation seeds. Morris screening, 20 trajectories x 9 points = 180 cells.
base: ../runtime_delivery.yaml
set:
  conditions: []   # the parameters set the latency; runtime_delivery's slow_3x would override it
  policies:
    - kind: never
    - kind: always
    - kind: fixed
      k: [1, 2, 3, 5]
    - kind: stage_rule   # one action per stage, tuned per cell among act, plan and verify
      actions: [ACT, "THINK(planner,2)", "THINK(verifier,2)"]
  evaluation.seeds: 5
  evaluation.episodes: 40
  evaluation.validation_seeds: 2
parameters:
  - {path: llm.latency.inflation, range: [1.0, 3.0]}     # x the calibrated latency
  - {path: llm.latency.cv_scale, range: [0.5, 2.0]}      # x its coefficient of variation
  - {path: llm.concurrency, range: [1, 4], integer: true}  # slots: one robot, no load: cannot matter
  - {path: "budget.tokens[1]", range: [1500, 4500]}     # the top of the per-episode budget
  - {path: task.deadline_s, range: [8.0, 20.0]}
  - {path: task.p_manip, range: [0.05, 0.45]}            # a grasp fails
  - {path: task.p_break, range: [0.1, 0.6]}              # a failed grasp breaks the object
  - {path: reward.lam_tokens, range: [0.0, 1.0]}         # the token price in the reward
outputs:
  - {policy: always, metric: time_s}
  - {policy: always, metric: tsr}
  - {policy: never, metric: tsr}
  - {policy: stage_rule, metric: tsr}
  - {policy: stage_rule, metric: return}
decisions:
  - {policy: stage_rule, stage: pick, actions: ["THINK(verifier,2)"]}
  - {policy: fixed}   # the tuned k
method: morris
morris: {trajectories: 20, levels: 4}
sobol: {n: 64}
seed: 0
