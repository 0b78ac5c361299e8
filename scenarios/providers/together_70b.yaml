# Calibrated from ../data/llmperf/together_70b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 150 samples from ../data/llmperf/together_70b.json (w=0.7323 mu1=0.879 sigma1=0.06114 mu2=0.983 sigma2=0.1522; KS p 1, BIC 13.3, best; p50/p90/p95/p99 errors +0.0%, -0.9%, +2.1%, -0.9%)
  latency:
    dist: mixture
    components:
      - {weight: 0.732263, dist: lognormal, mean_s: 2.41304, std_s: 0.147678}
      - {weight: 0.267737, dist: lognormal, mean_s: 2.70347, std_s: 0.41374}
    inflation: 1.0
    cv_scale: 1.0
