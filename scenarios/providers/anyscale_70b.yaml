# Calibrated from ../data/llmperf/anyscale_70b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 150 samples from ../data/llmperf/anyscale_70b.json (w=0.0567 mu1=0.5082 sigma1=0.5283 mu2=0.8552 sigma2=0.1559; KS p 0.036, BIC 194.3, best; p50/p90/p95/p99 errors +3.5%, -2.1%, -2.1%, -5.9%)
  latency:
    dist: mixture
    components:
      - {weight: 0.0566979, dist: lognormal, mean_s: 1.91121, std_s: 1.08433}
      - {weight: 0.943302, dist: lognormal, mean_s: 2.38056, std_s: 0.373297}
    inflation: 1.0
    cv_scale: 1.0
