"""Errors of the bus package: :class:`BusError` is the root of every user-facing one, and each
subclasses a built-in so callers may catch broadly."""

__all__ = ["BusError", "BusTimeout", "BusUnreachable"]


class BusError(ValueError):
    """Bad input to the bus: an invalid key part, run id, link spec field or message type.

    The message names the field and the problem, so the command line can print it on one line.
    """


class BusTimeout(BusError, TimeoutError):
    """Waiting on the bus (for liveliness tokens, a router, a reply) took longer than allowed."""


class BusUnreachable(BusError, ConnectionError):
    """A Zenoh session could not be opened, or the router could not be started or reached."""
