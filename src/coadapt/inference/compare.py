"""Model comparison by participant-level PSIS-LOO: BAM with k = 1, 2, 3 against a null."""

from __future__ import annotations

import warnings

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np

from coadapt.inference import idata as idata_mod
from coadapt.inference.fit import fit
from coadapt.models import bam, bam_model as bm


def null_fit(sessions, task, *, k: int = 3, eps: float | None = None, draws: int = 4000, seed: int = 0,
             preferred_mode=None, num_grid: int = 4000):
    """The non-adaptive null (alpha = 0: the person follows their own dominant mode).

    Its only parameter is eps; its posterior is computed exactly on a fine grid in
    ``logit(eps)`` (prior Beta(1, 19)) and sampled by inverse CDF; with eps fixed the
    log-likelihood is exact and the same for every draw.

    Returns:
      `arviz.InferenceData` with ``alpha`` (all zero), ``eps`` when inferred, and the
      participant log-likelihood ``log_likelihood.human_action``.
    """
    feats = bam.features(sessions, task, k=k, preferred_mode=preferred_mode)
    counts = bam.class_counts(feats)  # [P, C]

    def ll(e):
        lp = bam.class_log_probs(jnp.zeros(()), e, feats.num_actions)
        return jnp.sum(jnp.where(counts > 0, counts * jnp.where(jnp.isfinite(lp), lp, bm.LOG_ZERO), 0.0), axis=-1)

    num_p = feats.num_participants
    posterior = {"alpha": np.zeros((1, draws, num_p))}
    if eps is None:
        x = jnp.linspace(-12.0, 6.0, num_grid)
        e_grid = jax.nn.sigmoid(x)
        per = jax.lax.map(ll, e_grid, batch_size=256)  # [G, P]
        log_post = per.sum(1) + (bm.EPS_PRIOR[0] - 1) * jnp.log(e_grid) + (bm.EPS_PRIOR[1] - 1) * jnp.log1p(-e_grid)
        log_post = log_post + jnp.log(e_grid) + jnp.log1p(-e_grid)  # Jacobian of the logit grid
        w = np.exp(np.asarray(log_post - log_post.max(), np.float64))
        cdf = np.cumsum(w) / w.sum()
        u = np.random.default_rng(seed).uniform(size=draws)
        idx = np.minimum(np.searchsorted(cdf, u), num_grid - 1)
        jitter = np.random.default_rng(seed + 1).uniform(-0.5, 0.5, size=draws) * float(x[1] - x[0])
        eps_d = 1.0 / (1.0 + np.exp(-(np.asarray(x)[idx] + jitter)))
        by_p = np.asarray(jax.lax.map(ll, jnp.asarray(eps_d, jnp.float32), batch_size=256))
        posterior["eps"] = eps_d[None]
    else:
        by_p = np.broadcast_to(np.asarray(ll(jnp.asarray(eps, jnp.float32))), (draws, num_p))
    return idata_mod.build(
        posterior, participant_ids=sessions.participant_ids, log_likelihood=np.asarray(by_p)[None],
        attrs={"model": "bam-null", "k": int(k), "alpha_prior": "zero", "method": "exact",
               "eps_fixed": float("nan") if eps is None else float(eps), "seed": int(seed)},
    )


def compare_k(sessions, task, ks=(1, 2, 3), include_null: bool = True, null_k: int | None = None, **fit_options):
    """Compare BAM with history lengths ``ks`` (and the alpha = 0 null) by LOO.

    LOO is over participants: each participant's log-likelihood given a population draw
    with their own alpha integrated out (the ``log_likelihood`` group), so leaving one out
    is leaving one person out.

    Args:
      sessions, task: the logs.
      ks: history lengths to fit.
      include_null: add the non-adaptive null (alpha = 0, eps as in ``fit_options``).
      null_k: the null's history length for ``m_h`` (default ``max(ks)``).
      **fit_options: passed to `coadapt.inference.fit` (e.g. ``eps``, ``alpha_prior``).

    Returns:
      ``(table, fits)``: the `arviz.compare` table (ranked by ``elpd_loo``; its
      ``warning`` column flags Pareto k > 0.7) and ``{name: InferenceData}``.
    """
    fit_options.setdefault("step_log_likelihood", False)
    fit_options.setdefault("prior_draws", 0)
    fits = {f"k={k}": fit(sessions, task, k=k, **fit_options) for k in ks}
    if include_null:
        fits["null"] = null_fit(sessions, task, k=max(ks) if null_k is None else null_k, eps=fit_options.get("eps"),
                                seed=fit_options.get("seed", 0))
    with warnings.catch_warnings():
        # arviz warns about high Pareto k; the table keeps that in its `warning` column
        warnings.simplefilter("ignore", UserWarning)
        table = az.compare(fits, ic="loo")
    return table, fits
