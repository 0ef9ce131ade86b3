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


def _ess(x, lags: int = 16):
    """Geyer's initial monotone sequence estimator, as in arviz's ``_ess``; x ``[V, M, N]``.

    The autocovariances of the first ``lags`` lags are direct sums (one ``einsum`` per lag,
    several times faster than the FFT for many parameters); Geyer's sequence of a
    well-mixed chain ends within them. Elements whose sequence runs past them get the FFT's
    full autocovariance. Both give arviz's value up to rounding.
    """
    v, m_chains, n = x.shape
    if n < 4 * lags:
        return _ess_fft(x)
    centred = x - x.mean(axis=2, keepdims=True)
    acov = np.stack([np.einsum("vmi,vmi->vm", centred[..., : n - k], centred[..., k:]) for k in range(lags)], axis=-1) / n
    out, done = _geyer(x, acov, n)
    if not done.all():
        out[~done] = _ess_fft(x[~done])
    return out


def _ess_fft(x):
    m_chains, n = x.shape[1:]
    centred = x - x.mean(axis=2, keepdims=True)
    size = next_fast_len(2 * n)
    spec = np.fft.rfft(centred, n=size, axis=2)
    acov = np.fft.irfft(spec * np.conjugate(spec), n=size, axis=2)[:, :, :n] / n  # [V, M, N]
    return _geyer(x, acov, n)[0]


def _geyer(x, acov, n):
    """ESS from the autocovariances ``acov [V, M, L]`` of the first L lags (L = n: all).

    Returns ``(ess [V], done [V])``: done where the sequence ended within the L lags given
    (always, for L = n).
    """
    m_chains, num_lags = x.shape[1], acov.shape[2]
    mean_var = acov[:, :, 0].mean(axis=1) * n / (n - 1)
    var_plus = mean_var * (n - 1) / n
    if m_chains > 1:
        var_plus = var_plus + np.var(x.mean(axis=2), axis=1, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = 1.0 - (mean_var[:, None] - acov.mean(axis=1)) / var_plus[:, None]  # [V, L]
    rho[:, 0] = 1.0
    t_last = n - 4 if (n - 4) % 2 == 1 else n - 5  # the last odd t with t < n - 3
    m_max = (t_last + 1) // 2
    if num_lags < n:  # the pairs the given lags determine
        m_max = min(m_max, num_lags // 2 - 1)
    pairs = rho[:, 0 : 2 * m_max + 2 : 2] + rho[:, 1 : 2 * m_max + 2 : 2]  # [V, m_max + 1]
    stop = pairs[:, 1:] <= 0.0
    found = stop.any(axis=1)
    first = np.where(found, stop.argmax(axis=1) + 1, m_max)  # the first non-positive pair
    idx = np.arange(pairs.shape[1])[None, :]
    kept = np.where(idx < first[:, None], pairs, np.inf)
    kept = np.minimum.accumulate(kept, axis=1)  # Geyer's monotone sequence
    kept = np.where(idx < first[:, None], kept, 0.0)
    even_after = np.take_along_axis(rho, np.minimum(2 * first, rho.shape[1] - 1)[:, None], axis=1)[:, 0]
    tau = -1.0 + 2.0 * kept.sum(axis=1) + np.where(even_after > 0, even_after, 0.0)
    total = m_chains * n
    tau = np.maximum(tau, 1.0 / np.log10(total))
    return total / tau, (found | (num_lags >= n))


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


def _ranks_z(flat, order):
    """Normal scores of ``flat [V, n]`` given its sort ``order``, and the sorted values.

    Without ties the scores are a table of ``n`` values scattered by the inverse
    permutation; rows with ties get average ranks from the sorted values (as `_average_rank`).
    """
    v, n = flat.shape
    s = np.take_along_axis(flat, order, axis=1)
    new = np.ones(s.shape, bool)
    new[:, 1:] = s[:, 1:] != s[:, :-1]
    scores = np.broadcast_to(ndtri((np.arange(1.0, n + 1.0) - 0.375) / (n + 0.25)), (v, n))
    tied = ~new.all(axis=1)
    if tied.any():
        scores = np.array(scores)
        i = np.broadcast_to(np.arange(n), (int(tied.sum()), n))
        nt = new[tied]
        end = np.ones(nt.shape, bool)
        end[:, :-1] = nt[:, 1:]
        first = np.maximum.accumulate(np.where(nt, i, 0), axis=1)
        last = np.minimum.accumulate(np.where(end, i, n - 1)[:, ::-1], axis=1)[:, ::-1]
        scores[tied] = ndtri(((first + last) / 2.0 + 1.0 - 0.375) / (n + 0.25))
    z = np.empty(v * n)
    z[(order + (np.arange(v) * n)[:, None]).reshape(-1)] = scores.reshape(-1)  # the inverse permutation
    return z.reshape(v, n), s


def summary_diagnostics(x, hdi_prob: float = 0.94) -> dict:
    """`all_diagnostics` and `hdi` of ``[chain, draw, ...]`` draws in two sorts per element.

    The same values (tests compare them), computed faster for many parameters: with an even
    number of draws the split chains hold every draw, so one sort gives the ranks (normal
    scores looked up in a table unless there are ties), the median, the tail quantiles and
    the HDI; the folded draws take the second sort. Returns ``all_diagnostics``'s keys plus ``hdi`` ``[..., 2]``.

    Example:
      >>> import numpy as np
      >>> x = np.random.default_rng(0).normal(size=(4, 500, 3))
      >>> d = summary_diagnostics(x)
      >>> bool(np.allclose(d["ess_bulk"], all_diagnostics(x)["ess_bulk"])), d["hdi"].shape
      (True, (3, 2))
    """
    xs, shape = _to_vmn(x)
    v, m, n = xs.shape
    if n % 2 or n < 8:
        return {**all_diagnostics(x), "hdi": hdi(x, hdi_prob)}
    flat = xs.reshape(v, m * n)
    order = np.argsort(flat, axis=1)
    z, s = _ranks_z(flat, order)
    total = m * n
    median = 0.5 * (s[:, (total - 1) // 2] + s[:, total // 2])
    keep = int(np.floor(hdi_prob * total))
    width = s[:, keep:] - s[:, : total - keep]
    start = np.argmin(width, axis=1)
    rows = np.arange(v)
    interval = np.stack([s[rows, start], s[rows, start + keep]], axis=-1)
    pos = np.array([0.05, 0.95]) * (total - 1)  # np.quantile's linear interpolation
    lo, frac = np.floor(pos).astype(int), pos - np.floor(pos)
    hi = np.minimum(lo + 1, total - 1)
    levels = s[:, lo] * (1 - frac) + s[:, hi] * frac  # [V, 2]
    folded = np.abs(flat - median[:, None])
    zf, _ = _ranks_z(folded, np.argsort(folded, axis=1))
    zs, zfs = _split(z.reshape(v, m, n)), _split(zf.reshape(v, m, n))
    sq = (xs - flat.mean(axis=1)[:, None, None]) ** 2
    ind_lo = (xs <= levels[:, 0, None, None]).astype(np.float64)
    ind_hi = (xs <= levels[:, 1, None, None]).astype(np.float64)
    ess_z, ess_x, ess_sq, ess_lo, ess_hi = (_ess(zs), _ess(_split(xs)), _ess(_split(sq)), _ess(_split(ind_lo)),
                                            _ess(_split(ind_hi)))
    sd = flat.std(axis=1, ddof=1)
    evar = sq.reshape(v, -1).mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        mcse_mean = sd / np.sqrt(ess_x)
        varvar = ((sq.reshape(v, -1) ** 2).mean(axis=1) - evar**2) / ess_sq
        mcse_sd = np.sqrt(varvar / evar / 4)
    out = {"mcse_mean": mcse_mean, "mcse_sd": mcse_sd, "ess_bulk": ess_z, "ess_tail": np.minimum(ess_lo, ess_hi),
           "r_hat": np.maximum(_rhat_basic(zs), _rhat_basic(zfs))}
    out = {k: val.reshape(shape) for k, val in out.items()}
    out["hdi"] = interval.reshape(shape + (2,))
    return out
