# Calibrated from ../data/llmperf/replicate_13b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 150 samples from ../data/llmperf/replicate_13b.json (w=0.8918 mu1=1.971 sigma1=0.4039 mu2=2.822 sigma2=0.09563; KS p 0.43, BIC 826.7; p50/p90/p95/p99 errors -2.1%, +0.5%, +2.1%, +3.9%)
  latency:
    dist: mixture
    components:
      - {weight: 0.89181, dist: lognormal, mean_s: 7.78601, std_s: 3.27761}
      - {weight: 0.10819, dist: lognormal, mean_s: 16.8798, std_s: 1.61795}
    inflation: 1.0
    cv_scale: 1.0
