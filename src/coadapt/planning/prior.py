"""The planner's prior over the alpha grid, from a fitted BAM posterior.

Each grid value ``g_j`` stands for the cell of alphas nearest to it (cell edges at the
midpoints between grid values, the outer cells reaching 0 and 1). Two discretisations:

* ``"predictive"`` (default when the posterior has the hierarchical hyperparameters
  ``alpha_mean`` and ``alpha_concentration``): the population's predictive alpha for a
  *new* participant, ``Beta(alpha_mean * c, (1 - alpha_mean) * c)`` averaged over the
  posterior draws, integrated over each cell (exact Beta CDF differences);
* ``"pooled"``: the share of all posterior draws of ``alpha`` (every chain, draw and
  participant) falling in each cell: the fitted participants' alphas, pooled.

Problems with the posterior or the grid (missing variables, draws outside their range)
raise `coadapt.errors.InputError`: they come from a user's file or options.

Letters: S posterior draws, Y grid values.
"""

from __future__ import annotations

import numpy as np

from coadapt.errors import InputError


def _edges(alpha_grid) -> np.ndarray:
    g = np.asarray(alpha_grid, np.float64)
    if g.ndim != 1 or len(g) < 1 or np.any(np.diff(g) <= 0) or np.any((g < 0) | (g > 1)):
        raise InputError(f"alpha_grid must be increasing values in [0, 1], got {alpha_grid}")
    mid = (g[1:] + g[:-1]) / 2
    return np.concatenate([[0.0], mid, [1.0]])


def _beta_cdf(x, a, b):
    from jax.scipy.special import betainc

    return np.asarray(betainc(np.asarray(a, np.float32), np.asarray(b, np.float32), np.asarray(x, np.float32)), np.float64)


def _check_hyper(mean, conc) -> None:
    """Refuse population draws a Beta cannot be built from."""
    if mean.size == 0 or mean.shape != conc.shape:
        raise InputError("prior_from_posterior: alpha_mean and alpha_concentration need the same, non-empty shape")
    if not (np.all(np.isfinite(mean)) and np.all((mean >= 0) & (mean <= 1))):
        raise InputError("prior_from_posterior: alpha_mean draws must be finite and in [0, 1]")
    if not (np.all(np.isfinite(conc)) and np.all(conc > 0)):
        raise InputError("prior_from_posterior: alpha_concentration draws must be finite and positive")


def _posterior_var(posterior, name):
    post = getattr(posterior, "posterior", posterior)
    try:
        return np.asarray(post[name], np.float64)
    except (KeyError, TypeError, IndexError):
        return None


def prior_from_posterior(posterior, alpha_grid, method: str = "auto", floor: float = 0.0) -> np.ndarray:
    """Discretise a BAM posterior onto the planner's alpha grid.

    Args:
      posterior: an arviz ``InferenceData`` (its ``posterior`` group), an xarray Dataset
        or dict with ``alpha`` (and optionally ``alpha_mean``, ``alpha_concentration``), or
        an array of alpha draws (pooled).
      alpha_grid: ``[Y]`` increasing grid values in [0, 1].
      method: ``"predictive"``, ``"pooled"``, or ``"auto"`` (predictive when the
        hyperparameters are there, pooled otherwise).
      floor: mix in this much of the uniform prior (keeps every value possible).

    Returns:
      float64 ``[Y]`` probabilities summing to one.

    Raises:
      InputError: the grid is not increasing in [0, 1], the variables ``method`` needs are
        missing, or their draws are out of range.

    Example:
      >>> import numpy as np
      >>> prior_from_posterior(np.array([0.1, 0.2, 0.9, 0.95]), [0.0, 0.5, 1.0]).tolist()
      [0.5, 0.0, 0.5]
      >>> p = prior_from_posterior({"alpha_mean": np.full(10, 0.5), "alpha_concentration": np.full(10, 2.0)}, [0.0, 0.5, 1.0])
      >>> [round(float(v), 3) for v in p]   # Beta(1, 1): the cells' widths
      [0.25, 0.5, 0.25]
    """
    edges = _edges(alpha_grid)
    if isinstance(posterior, np.ndarray) or isinstance(posterior, (list, tuple)):
        mean = conc = None
        draws = np.asarray(posterior, np.float64)
    else:
        mean = _posterior_var(posterior, "alpha_mean")
        conc = _posterior_var(posterior, "alpha_concentration")
        draws = _posterior_var(posterior, "alpha")
    if method == "auto":
        method = "predictive" if mean is not None and conc is not None else "pooled"
    if method == "predictive":
        if mean is None or conc is None:
            raise InputError("prior_from_posterior(method='predictive'): needs alpha_mean and alpha_concentration draws")
        _check_hyper(mean, conc)
        a = (mean * conc).reshape(-1, 1)
        b = ((1 - mean) * conc).reshape(-1, 1)
        cdf = _beta_cdf(edges[None, :], np.maximum(a, 1e-6), np.maximum(b, 1e-6))  # [S, Y + 1]
        cdf[:, 0], cdf[:, -1] = 0.0, 1.0
        probs = np.clip(np.diff(cdf, axis=1), 0.0, None).mean(axis=0)
    elif method == "pooled":
        if draws is None:
            raise InputError("prior_from_posterior(method='pooled'): needs alpha draws")
        flat = draws.reshape(-1)
        if flat.size == 0 or np.any(~np.isfinite(flat)) or np.any((flat < 0) | (flat > 1)):
            raise InputError("prior_from_posterior: alpha draws must be finite and in [0, 1]")
        cell = np.clip(np.searchsorted(edges, flat, side="right") - 1, 0, len(edges) - 2)
        probs = np.bincount(cell, minlength=len(edges) - 1).astype(np.float64)
    else:
        raise ValueError(f"prior_from_posterior: unknown method {method!r} (expected auto, predictive or pooled)")
    probs = probs / probs.sum()
    if floor:
        probs = (1 - floor) * probs + floor / len(probs)
    return probs
