# Calibrated from ../data/llmperf/fireworks_70b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 150 samples from ../data/llmperf/fireworks_70b.json (w=0.006667 mu1=0.9577 sigma1=0.002 mu2=1.328 sigma2=0.067; KS p 0.99, BIC 41.4, best; p50/p90/p95/p99 errors -0.1%, -0.5%, +0.0%, -1.8%)
  latency:
    dist: mixture
    components:
      - {weight: 0.00666666, dist: lognormal, mean_s: 2.60569, std_s: 0.00521138}
      - {weight: 0.993333, dist: lognormal, mean_s: 3.78063, std_s: 0.253596}
    inflation: 1.0
    cv_scale: 1.0
