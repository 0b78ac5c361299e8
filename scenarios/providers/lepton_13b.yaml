# Calibrated from ../data/llmperf/lepton_13b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # lognormal fitted to 20 samples from ../data/llmperf/lepton_13b.json (mu=1.257 sigma=0.05334; KS p 0.86, BIC -4.2, best; p50/p90/p95/p99 errors +0.3%, +2.4%, -0.6%, -0.5%)
  latency:
    dist: lognormal
    mean_s: 3.52095
    p95_s: 3.83834
    inflation: 1.0
    cv_scale: 1.0
  # from 150 requests of ../data/llmperf/lepton_13b.json: 130 rate-limited (429), 0 other failures; llmperf does not retry
  faults:
    rpm: 11.3604
    max_retries: 0
