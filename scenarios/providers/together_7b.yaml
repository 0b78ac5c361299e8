# Calibrated from ../data/llmperf/together_7b.json by `python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).
llm:
  # shifted_lognormal fitted to 150 samples from ../data/llmperf/together_7b.json (shift=1.589 mu=-0.3665 sigma=0.3144; KS p 0.96, BIC -16.4, best; p50/p90/p95/p99 errors -0.4%, +1.2%, +1.2%, +0.7%)
  latency:
    dist: lognormal
    mean_s: 2.31743
    std_s: 0.234742
    shift_s: 1.58918
    inflation: 1.0
    cv_scale: 1.0
