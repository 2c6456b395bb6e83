"""Errors of the swarm package; each subclasses a built-in so callers may catch broadly."""

__all__ = ["GridswarmError", "LaunchError", "RecordingError", "ScenarioError", "StudyError",
           "UsageError"]


class GridswarmError(Exception):
    """Base of every user-facing error: the CLI prints its message on one line, exit code 2."""


class ScenarioError(GridswarmError, ValueError):
    """A scenario file is missing, malformed, or names impossible values."""


class RecordingError(GridswarmError, ValueError):
    """A recording (MCAP or .rrd) is missing, not ours, or damaged beyond repair."""


class UsageError(GridswarmError, ValueError):
    """A command-line option, or a combination of options, that cannot be carried out."""


class LaunchError(GridswarmError, OSError):
    """A process of the swarm did not start, or died in a way the run cannot survive."""


class StudyError(GridswarmError, ValueError):
    """A study file (``gridswarm sweep``) is missing, malformed, or varies what cannot be."""
