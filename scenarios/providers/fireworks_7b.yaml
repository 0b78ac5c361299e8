# Calibrated from ../data/llmperf/fireworks_7b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 150 samples from ../data/llmperf/fireworks_7b.json (w=0.9513 mu1=0.6819 sigma1=0.02588 mu2=0.7541 sigma2=0.1979; KS p 0.45, BIC -371.8, best; p50/p90/p95/p99 errors -0.1%, -0.0%, +0.9%, -1.8%)
  latency:
    dist: mixture
    components:
      - {weight: 0.951257, dist: lognormal, mean_s: 1.9783, std_s: 0.0512062}
      - {weight: 0.0487434, dist: lognormal, mean_s: 2.1677, std_s: 0.433312}
    inflation: 1.0
    cv_scale: 1.0
