# Calibrated from ../data/llmperf/anyscale_13b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # shifted_lognormal fitted to 150 samples from ../data/llmperf/anyscale_13b.json (shift=0.7583 mu=-0.6968 sigma=0.2873; KS p 0.62, BIC -142.5, best; p50/p90/p95/p99 errors -0.3%, +0.4%, -0.4%, +0.7%)
  latency:
    dist: lognormal
    mean_s: 1.27742
    std_s: 0.152286
    shift_s: 0.758264
    inflation: 1.0
    cv_scale: 1.0
