# Calibrated from ../data/llmperf/replicate_7b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # empirical replay of 150 samples (mean 4.746 s); path is relative to the scenario file
  latency:
    dist: empirical
    path: ../data/llmperf/replicate_7b.json
    inflation: 1.0
    cv_scale: 1.0
