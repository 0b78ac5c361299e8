"""Regenerate ``scenarios/providers/`` (one calibrated ``llm:`` block per shipped llmperf file),
its README table and the worst file's figure (docs/calibration.md).

The generator is ``rarrl_des.studies.provider_blocks``; this is its command line:

    python analysis/provider_blocks.py [--out scenarios/providers] [--figure PATH]
"""

from _cli import guard

from rarrl_des.studies.provider_blocks import main

if __name__ == "__main__":
    guard(main)
