"""Errors of the plant package; each subclasses a built-in so callers may catch broadly."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from plant.envelope import Divergence

__all__ = ["DivergedError", "IntegrationError", "ModelError", "PlantError", "StepLimitError"]


class PlantError(Exception):
    """Base of every error raised by the plant package."""


class ModelError(PlantError, ValueError):
    """A system, override, load or event names an impossible value; the message names the key."""


class IntegrationError(PlantError, ArithmeticError):
    """The integrator failed: a non-finite state or a singular iteration matrix."""


class StepLimitError(IntegrationError):
    """The integrator's step is at its floor: a chunk's budget of substeps is spent.

    Attributes
    ----------
    h : float
        The last step length tried, s.
    """

    def __init__(self, message: str, h: float) -> None:
        super().__init__(message)
        self.h = h


class DivergedError(IntegrationError):
    """The plant left its physical envelope (:meth:`plant.model.Simulator.advance`).

    Attributes
    ----------
    divergence : plant.envelope.Divergence
        When, which DG, which quantity and its value.
    exit_code : int
        The exit code of a command whose run diverged (3).
    """

    exit_code = 3

    def __init__(self, divergence: Divergence) -> None:
        super().__init__(divergence.line)
        self.divergence = divergence
