# Calibrated from ../data/llmperf/fireworks_13b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 150 samples from ../data/llmperf/fireworks_13b.json (w=0.0332 mu1=1.119 sigma1=0.04755 mu2=1.284 sigma2=0.03101; KS p 0.66, BIC -162.3, best; p50/p90/p95/p99 errors +0.4%, -0.2%, -0.0%, +0.8%)
  latency:
    dist: mixture
    components:
      - {weight: 0.0332007, dist: lognormal, mean_s: 3.06635, std_s: 0.145878}
      - {weight: 0.966799, dist: lognormal, mean_s: 3.61106, std_s: 0.112006}
    inflation: 1.0
    cv_scale: 1.0
