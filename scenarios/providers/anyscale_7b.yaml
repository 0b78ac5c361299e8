# Calibrated from ../data/llmperf/anyscale_7b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 150 samples from ../data/llmperf/anyscale_7b.json (w=0.9268 mu1=1.073 sigma1=0.05176 mu2=1.158 sigma2=0.0021; KS p 0.69, BIC -119.6, best; p50/p90/p95/p99 errors -0.4%, -0.1%, -0.1%, +0.5%)
  latency:
    dist: mixture
    components:
      - {weight: 0.926751, dist: lognormal, mean_s: 2.92867, std_s: 0.151682}
      - {weight: 0.0732485, dist: lognormal, mean_s: 3.1825, std_s: 0.00668372}
    inflation: 1.0
    cv_scale: 1.0
