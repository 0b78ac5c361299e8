"""The paper's studies, the what-if studies and ``reproduce``: users of the public API.

One module per study. The seven paper studies (``main_results``, ``runtime_table``,
``budget_shock``, ``latency_robustness``, ``ceiling``, ``ablation``, ``calibration_transfer``)
and the what-if ones (``whatif_latency``, ``fleet_latency_aware`` with its tables in
``fleet_latency_tables``) each have ``plan(opts)`` (the scenarios whose policies it trains) and
``run(opts) -> report.md``; ``study`` is what they share (options and run size, scenario edits,
training up front, running, the study's report). ``learning_results`` (RARRL over training
seeds) and ``validate_endpoint`` (docs/validation.md, with ``validate_queueing`` and
``validate_faults``) are the two stand-alone tables. ``reproduce`` runs the seven into one
folder. Their command lines are the thin scripts in the repository's ``analysis/``.

Nothing is imported here: ``import rarrl_des.studies.<name>`` loads only what that study needs.
"""
