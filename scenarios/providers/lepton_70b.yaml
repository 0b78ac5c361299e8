# Calibrated from ../data/llmperf/lepton_70b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # mixture fitted to 20 samples from ../data/llmperf/lepton_70b.json (w=0.1029 mu1=1.235 sigma1=0.1252 mu2=1.522 sigma2=0.0223; KS p 0.98, BIC -1.1, best; p50/p90/p95/p99 errors +0.0%, +0.5%, +1.0%, +0.1%)
  latency:
    dist: mixture
    components:
      - {weight: 0.102868, dist: lognormal, mean_s: 3.46469, std_s: 0.435369}
      - {weight: 0.897132, dist: lognormal, mean_s: 4.58386, std_s: 0.102213}
    inflation: 1.0
    cv_scale: 1.0
  # from 150 requests of ../data/llmperf/lepton_70b.json: 130 rate-limited (429), 0 other failures; llmperf does not retry
  faults:
    rpm: 8.95105
    max_retries: 0
