"""Errors of the agents package; each subclasses a built-in so callers may catch broadly."""

__all__ = ["AgentError"]


class AgentError(ValueError):
    """Bad input to an agent: e.g. a run configuration with no entry for its DG.

    The message names the key or field and the problem, so the command line prints it on one line.
    """
