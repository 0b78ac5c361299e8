"""User-facing errors: the CLI prints their message on one line and exits with code 2."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input (file, field, value), reported without a traceback."""

    exit_code = 2


class ScenarioError(UserError):
    """A scenario file that cannot be loaded or does not validate."""


class DataFileError(UserError):
    """A data file named by the user (latency trace, checkpoint) that cannot be used."""


class CheckpointError(UserError):
    """A checkpoint that is missing, corrupt, or does not fit the scenario."""


class SweepError(UserError):
    """A sweep file that cannot be loaded, or a sweep folder that cannot be used."""


class SweepCellsFailed(UserError):
    """Some sweep cells raised: the others are stored; ``failures.csv`` says which and why."""

    exit_code = 1


class EpisodeError(Exception):
    """An episode raised an unexpected exception (a bug, not a user mistake).

    Its one-line message names the scenario, policy, condition, split, seed and episode, so the
    episode can be replayed with ``rarrl-des trace``; the CLI exits with code 1.
    """

    exit_code = 1
