"""Rank-normalised split R-hat and bulk ESS, vectorised over parameters.

The same estimators as `arviz.rhat` (``method="rank"``) and `arviz.ess`
(``method="bulk"``) (Vehtari et al. 2021), computed for every trailing element at once:
arviz loops over elements in Python (~30 s for 10,000 participants' alphas of 4 x 1000
draws). Internally draws are laid out ``[V, chain, draw]`` so that every sort and sum
runs along contiguous memory. Tests check the results against arviz.
"""

from __future__ import annotations

import numpy as np
from scipy.fft import next_fast_len
from scipy.special import ndtri


def _to_vmn(x):
    """``[chain, draw, ...]`` -> contiguous ``[V, chain, draw]``."""
    x = np.asarray(x, np.float64)
    m, n = x.shape[:2]
    return np.ascontiguousarray(np.moveaxis(x.reshape(m, n, -1), 2, 0)), x.shape[2:]


def _split(x):
    half = x.shape[2] // 2
    return np.concatenate([x[:, :, :half], x[:, :, x.shape[2] - half :]], axis=1)


def _average_rank(x):
    """1-based ranks along the last axis (ties get their average rank); x ``[V, n]``."""
    n = x.shape[1]
    order = np.argsort(x, axis=1)
    s = np.take_along_axis(x, order, axis=1)
    i = np.broadcast_to(np.arange(n), s.shape)
    new = np.ones(s.shape, bool)
    new[:, 1:] = s[:, 1:] != s[:, :-1]
    rank = np.empty(s.shape)
    if new.all():  # no ties: the inverse permutation
        np.put_along_axis(rank, order, np.broadcast_to(np.arange(1.0, n + 1.0), s.shape), axis=1)
        return rank
    end = np.ones(s.shape, bool)
    end[:, :-1] = new[:, 1:]
    first = np.maximum.accumulate(np.where(new, i, 0), axis=1)
    last = np.minimum.accumulate(np.where(end, i, n - 1)[:, ::-1], axis=1)[:, ::-1]
    np.put_along_axis(rank, order, (first + last) / 2.0 + 1.0, axis=1)
    return rank


def _z_scale(x):
    v, m, n = x.shape
    rank = _average_rank(x.reshape(v, m * n))
    return ndtri((rank - 0.375) / (m * n + 0.25)).reshape(x.shape)


def _rhat_basic(x):
    n = x.shape[2]
    between = n * np.var(np.mean(x, axis=2), axis=1, ddof=1)
    within = np.mean(np.var(x, axis=2, ddof=1), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt((between / within + n - 1) / n)


def rhat(x) -> np.ndarray:
    """Rank-normalised split R-hat of ``[chain, draw, ...]`` draws, one per trailing element.

    Example:
      >>> import numpy as np
      >>> x = np.random.default_rng(0).normal(size=(4, 500))
      >>> bool(rhat(x) < 1.01)
      True
    """
    x, shape = _to_vmn(x)
    bulk = _rhat_basic(_z_scale(_split(x)))
    v = x.shape[0]
    folded = np.abs(x - np.median(x.reshape(v, -1), axis=1)[:, None, None])
    tail = _rhat_basic(_z_scale(_split(folded)))
    return np.maximum(bulk, tail).reshape(shape)


def _ess(x):
    """Geyer's initial monotone sequence estimator, as in arviz's ``_ess``; x ``[V, M, N]``."""
    m_chains, n = x.shape[1:]
    centred = x - x.mean(axis=2, keepdims=True)
    size = next_fast_len(2 * n)
    spec = np.fft.rfft(centred, n=size, axis=2)
    acov = np.fft.irfft(spec * np.conjugate(spec), n=size, axis=2)[:, :, :n] / n  # [V, M, N]
    mean_var = acov[:, :, 0].mean(axis=1) * n / (n - 1)
    var_plus = mean_var * (n - 1) / n
    if m_chains > 1:
        var_plus = var_plus + np.var(x.mean(axis=2), axis=1, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = 1.0 - (mean_var[:, None] - acov.mean(axis=1)) / var_plus[:, None]  # [V, N]
    rho[:, 0] = 1.0
    t_last = n - 4 if (n - 4) % 2 == 1 else n - 5  # the last odd t with t < n - 3
    m_max = (t_last + 1) // 2
    pairs = rho[:, 0 : 2 * m_max + 2 : 2] + rho[:, 1 : 2 * m_max + 2 : 2]  # [V, m_max + 1]
    stop = pairs[:, 1:] <= 0.0
    first = np.where(stop.any(axis=1), stop.argmax(axis=1) + 1, m_max)  # the first non-positive pair
    idx = np.arange(pairs.shape[1])[None, :]
    kept = np.where(idx < first[:, None], pairs, np.inf)
    kept = np.minimum.accumulate(kept, axis=1)  # Geyer's monotone sequence
    kept = np.where(idx < first[:, None], kept, 0.0)
    even_after = np.take_along_axis(rho, (2 * first)[:, None], axis=1)[:, 0]
    tau = -1.0 + 2.0 * kept.sum(axis=1) + np.where(even_after > 0, even_after, 0.0)
    total = m_chains * n
    tau = np.maximum(tau, 1.0 / np.log10(total))
    return total / tau


def ess_bulk(x) -> np.ndarray:
    """Bulk effective sample size of ``[chain, draw, ...]`` draws, one per trailing element.

    Example:
      >>> import numpy as np
      >>> x = np.random.default_rng(0).normal(size=(4, 500))
      >>> bool(ess_bulk(x) > 1500)
      True
    """
    x, shape = _to_vmn(x)
    return _ess(_z_scale(_split(x))).reshape(shape)


def _ess_tail(xs):
    levels = np.quantile(xs.reshape(xs.shape[0], -1), [0.05, 0.95], axis=1)  # [2, V]
    return np.minimum(*[_ess(_split((xs <= q[:, None, None]).astype(np.float64))) for q in levels])


def _mcse_mean(xs):
    sd = xs.reshape(xs.shape[0], -1).std(axis=1, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return sd / np.sqrt(_ess(_split(xs)))


def _mcse_sd(xs):
    v = xs.shape[0]
    sq = (xs - xs.reshape(v, -1).mean(axis=1)[:, None, None]) ** 2
    evar = sq.reshape(v, -1).mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        varvar = ((sq.reshape(v, -1) ** 2).mean(axis=1) - evar**2) / _ess(_split(sq))
        return np.sqrt(varvar / evar / 4)


def _per_element(fn, x):
    xs, shape = _to_vmn(x)
    return fn(xs).reshape(shape)


def ess_tail(x) -> np.ndarray:
    """Tail effective sample size: the smaller ESS of the 5% and 95% quantile indicators.

    Example:
      >>> import numpy as np
      >>> x = np.random.default_rng(0).normal(size=(4, 500))
      >>> bool(ess_tail(x) > 1000)
      True
    """
    return _per_element(_ess_tail, x)


def mcse_mean(x) -> np.ndarray:
    """Monte Carlo standard error of the mean: ``sd / sqrt(ess_mean)``."""
    return _per_element(_mcse_mean, x)


def mcse_sd(x) -> np.ndarray:
    """Monte Carlo standard error of the standard deviation (as `arviz.mcse(method="sd")`)."""
    return _per_element(_mcse_sd, x)


def hdi(x, prob: float = 0.94) -> np.ndarray:
    """``[..., 2]`` highest-density interval of ``[chain, draw, ...]`` draws, per trailing element.

    The narrowest interval holding ``floor(prob * n)`` + 1 of the ``n`` sorted draws, as `arviz.hdi`.

    Example:
      >>> import numpy as np
      >>> x = np.random.default_rng(0).normal(size=(4, 2500))
      >>> [round(float(v), 1) for v in hdi(x, 0.95)]   # about -1.96, 1.96
      [-1.9, 2.0]
    """
    x, shape = _to_vmn(x)
    flat = np.sort(x.reshape(x.shape[0], -1), axis=1)
    n = flat.shape[1]
    keep = int(np.floor(prob * n))
    width = flat[:, keep:] - flat[:, : n - keep]
    start = np.argmin(width, axis=1)
    rows = np.arange(flat.shape[0])
    return np.stack([flat[rows, start], flat[rows, start + keep]], axis=-1).reshape(shape + (2,))


def all_diagnostics(x) -> dict:
    """``mcse_mean, mcse_sd, ess_bulk, ess_tail, r_hat`` of ``[chain, draw, ...]`` draws at once.

    The same values as the functions above, sharing the layout and the rank normalisation
    of the split chains (the sorts dominate the cost at thousands of parameters).
    """
    xs, shape = _to_vmn(x)
    z = _z_scale(_split(xs))
    folded = np.abs(xs - np.median(xs.reshape(xs.shape[0], -1), axis=1)[:, None, None])
    out = {"mcse_mean": _mcse_mean(xs), "mcse_sd": _mcse_sd(xs), "ess_bulk": _ess(z), "ess_tail": _ess_tail(xs),
           "r_hat": np.maximum(_rhat_basic(z), _rhat_basic(_z_scale(_split(folded))))}
    return {k: v.reshape(shape) for k, v in out.items()}
