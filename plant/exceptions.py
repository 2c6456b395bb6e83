"""Errors of the plant package; each subclasses a built-in so callers may catch broadly."""

__all__ = ["IntegrationError", "ModelError", "PlantError"]


class PlantError(Exception):
    """Base of every error raised by the plant package."""


class ModelError(PlantError, ValueError):
    """A system, override, load or event names an impossible value; the message names the key."""


class IntegrationError(PlantError, ArithmeticError):
    """The integrator failed: a non-finite state or a singular iteration matrix."""
