"""Reading measured traces into arrays: latencies (CSV, one number per line, or llmperf's
per-request JSON) and request arrivals (the Azure LLM inference trace's CSV).

The loaders behind ``dist: empirical`` scenarios, ``llm.background`` traces and
``rarrl-des calibrate``. Every problem is a :class:`~rarrl_des.errors.DataFileError` whose
one-line message names the file (and the line or record of a bad value).

Modules: ``table`` (latency samples from a CSV or an llmperf file), ``llmperf`` (llmperf's
records, failures kept), ``arrivals`` (arrival times and token counts).
"""

from .arrivals import ARRIVAL_COLUMNS, ArrivalTrace, load_arrivals
from .llmperf import LLMPERF_FIELDS, RATE_LIMITED, LlmperfTrace, load_llmperf
from .table import JSON_COLUMNS, is_number, load_latency_samples

__all__ = ["ARRIVAL_COLUMNS", "JSON_COLUMNS", "LLMPERF_FIELDS", "RATE_LIMITED", "ArrivalTrace",
           "LlmperfTrace", "is_number", "load_arrivals", "load_latency_samples", "load_llmperf"]
