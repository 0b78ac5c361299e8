# Calibrated from ../data/llmperf/bedrock_13b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 53 samples from ../data/llmperf/bedrock_13b.json (w=0.381 mu1=1.372 sigma1=0.09782 mu2=1.386 sigma2=0.006558; KS p 0.83, BIC -56.8, best; p50/p90/p95/p99 errors -0.0%, -2.7%, -1.8%, +5.8%)
  latency:
    dist: mixture
    components:
      - {weight: 0.380988, dist: lognormal, mean_s: 3.96077, std_s: 0.388374}
      - {weight: 0.619012, dist: lognormal, mean_s: 3.99967, std_s: 0.026229}
    inflation: 1.0
    cv_scale: 1.0
  # from 150 requests of ../data/llmperf/bedrock_13b.json: 0 rate-limited (429), 97 other failures; llmperf does not retry
  faults:
    p_transient: 0.646667
    max_retries: 0
