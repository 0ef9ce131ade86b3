"""The exceptions and warnings coadapt raises for its users, at the bottom of the import order.

`InputError` is bad input from the user (logs, options, model files): the command line
turns it, and only it, into exit code 2. Anything else escaping is a bug (exit code 1).
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a log, an option, a model file, an observation."""


class ImpossibleObservation(InputError):
    """An observed action that has probability zero under every hidden value (SPEC section 6).

    The message names where it happened (participant, session, step).
    """


class ConvergenceWarning(UserWarning):
    """A fit whose diagnostics say its draws should not be trusted (R-hat, ESS, divergences, ELBO)."""


class CriterionWarning(UserWarning):
    """A model-selection criterion that may be unreliable (PSIS-LOO with Pareto k above 0.7)."""
