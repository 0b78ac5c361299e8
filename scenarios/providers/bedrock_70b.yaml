# Calibrated from ../data/llmperf/bedrock_70b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 101 samples from ../data/llmperf/bedrock_70b.json (w=0.5942 mu1=1.94 sigma1=0.008697 mu2=1.971 sigma2=0.08734; KS p 0.59, BIC 25.2, best; p50/p90/p95/p99 errors -0.3%, +0.1%, +1.4%, +5.3%)
  latency:
    dist: mixture
    components:
      - {weight: 0.594151, dist: lognormal, mean_s: 6.95805, std_s: 0.0605147}
      - {weight: 0.405849, dist: lognormal, mean_s: 7.20572, std_s: 0.630569}
    inflation: 1.0
    cv_scale: 1.0
  # from 150 requests of ../data/llmperf/bedrock_70b.json: 0 rate-limited (429), 49 other failures; llmperf does not retry
  faults:
    p_transient: 0.326667
    max_retries: 0
