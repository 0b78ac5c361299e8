# Calibrated from ../data/llmperf/lepton_7b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # gamma fitted to 20 samples from ../data/llmperf/lepton_7b.json (k=322.4 theta=0.01294; KS p 0.91, BIC 4.3, best; p50/p90/p95/p99 errors +0.2%, +0.4%, +0.3%, +2.9%)
  latency:
    dist: gamma
    mean_s: 4.17201
    std_s: 0.232348
    inflation: 1.0
    cv_scale: 1.0
  # from 150 requests of ../data/llmperf/lepton_7b.json: 130 rate-limited (429), 0 other failures; llmperf does not retry
  faults:
    rpm: 9.58771
    max_retries: 0
