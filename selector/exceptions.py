"""Errors of the selector package.

Every error is a :class:`ValueError`, so the command line prints it as one line and exits 2, and a
caller (the scenario loader, a notebook) may catch :class:`SelectorError` alone.
"""

__all__ = [
    "ExactLimitError",
    "GraphError",
    "NoSpanningTreeError",
    "ParameterError",
    "SelectorError",
]


class SelectorError(ValueError):
    """Base of every selector error; the message is one line naming the input and the problem."""


class GraphError(SelectorError):
    """A communication graph is missing, malformed, or not numbered 1..N."""


class NoSpanningTreeError(GraphError):
    """No pinning set of the requested size reaches every DG; the message names the unreached."""


class ParameterError(SelectorError):
    """A parameter is out of its domain: m, the rate, the gains, or the method name."""


class ExactLimitError(ParameterError):
    """The exhaustive search was asked for more pinning sets than it is allowed to examine."""
