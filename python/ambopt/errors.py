"""Exceptions raised by ambopt.

- :class:`ModelError` (a :class:`ValueError`): a rotor model, a model file or an
  argument is invalid. The message names the field, its value and the allowed range.
- :class:`NumericalError` (a :class:`RuntimeError`): a numerical method failed
  (an eigen-solver did not converge, a mode cannot be normalized, ...).
- :class:`UnstableSystemError` (a :class:`ValueError`): a quantity that exists only
  for a stable system (a Lyapunov solution, an H2 norm) was asked of an unstable one;
  the message names the offending eigenvalue.

Plain :class:`ValueError` is raised for bad arguments of functions; ``ModelError``
is a subclass, so ``except ValueError`` catches both.
"""

from __future__ import annotations

from ambopt._core import NumericalError, UnstableSystemError

__all__ = ["ModelError", "NumericalError", "UnstableSystemError"]


class ModelError(ValueError):
    """An invalid rotor model description or model file."""
