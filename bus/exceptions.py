"""Errors of the bus package; each subclasses a built-in so callers may catch broadly."""

__all__ = ["BusError", "BusTimeout"]


class BusError(ValueError):
    """Bad input to the bus: an invalid key part, run id, link spec field or message type.

    The message names the field and the problem, so the command line can print it on one line.
    """


class BusTimeout(TimeoutError):
    """Waiting on the bus (for liveliness tokens, a router, a reply) took longer than allowed."""
