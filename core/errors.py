"""The project's exception hierarchy.

Every error a user can cause with bad input is a :class:`CadenceError`, itself a ``ValueError``, so callers that
only know the standard library can still catch it.  The service maps these classes to HTTP 4xx answers.

- :class:`DemonstrationError` — a demonstration (or a set of them) that cannot be used as given.
- :class:`ConfigurationError` — an option or hyperparameter outside its domain.
- :class:`NotFittedError` — a model used before ``fit``.
- :class:`InfeasibleRequestError` — a generation/planning request that cannot be satisfied.
"""

from __future__ import annotations


class CadenceError(ValueError):
    """Base class of every error Cadence raises on purpose."""


class DemonstrationError(CadenceError):
    """A demonstration is malformed; the message says which one and what to change."""


class ConfigurationError(CadenceError):
    """An option has a value outside its domain; the message names the option."""


class NotFittedError(CadenceError):
    """A model was used before it was fitted."""


class InfeasibleRequestError(CadenceError):
    """A request (goal, via-point, limits, obstacles) cannot be satisfied; ``reasons`` lists why."""

    def __init__(self, message: str, reasons: list[str] | None = None) -> None:
        super().__init__(message)
        self.reasons = list(reasons) if reasons else [message]
