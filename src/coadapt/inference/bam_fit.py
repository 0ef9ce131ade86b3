"""Fit BAM to logged sessions by NUTS or SVI (SPEC sections 3 and 5).

The default path scores sufficient statistics with alpha_i collapsed (see
`coadapt.models.bam_model`): NUTS or SVI sees only ``(alpha_mean,
alpha_concentration, eps)``; each participant's alpha is then drawn exactly from its
conditional given every population draw (Rao-Blackwellised). ``collapse=False`` runs
the straightforward model instead (explicit alpha_i, one likelihood term per step).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.inference import conditional, idata as idata_mod
from coadapt.inference.runners import Draws, run_nuts, run_svi
from coadapt.models import bam, bam_model as bm

PRIORS = bm.ALPHA_PRIORS


def fit_bam(sessions, task, *, k: int = 3, preferred_mode=None, **options):
    """Fit BAM to `Sessions` of ``task``; see `fit_features` for the options.

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying, simulate
      >>> from coadapt.robots import fixed_robot
      >>> task = table_carrying()
      >>> params = bam.Params.create(alpha=[0.1, 0.5, 0.9], eps=0.05)
      >>> logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), params, jax.random.PRNGKey(0), 3)
      >>> post = fit_bam(logs, task, chains=2, draws=200, warmup=200, progress=False)
      >>> post.posterior["alpha"].dims
      ('chain', 'draw', 'participant')
    """
    feats = bam.features(sessions, task, k=k, preferred_mode=preferred_mode)
    return fit_features(feats, participant_ids=sessions.participant_ids, session_ids=sessions.session_ids,
                        k=k, **options)


def fit_features(
    feats: bam.Features,
    *,
    participant_ids=None,
    session_ids=None,
    k: int = 3,
    alpha_prior: str = "hierarchical",
    alpha_grid=None,
    eps: float | None = None,
    method: str = "nuts",
    chains: int = 4,
    draws: int = 1000,
    warmup: int = 1000,
    seed: int = 0,
    progress: bool = True,
    collapse: bool = True,
    log_likelihood: str = "auto",
    svi_steps: int = 3000,
    learning_rate: float = 0.05,
    num_nodes: int = 128,
    target_accept_prob: float = 0.8,
):
    """Fit BAM to precomputed features.

    Args:
      feats: `bam.Features` of the logs.
      participant_ids, session_ids: id arrays (default ``0..P-1`` / ``0..S-1``).
      k: the history length the features were computed with (recorded in attrs).
      alpha_prior: ``"hierarchical"`` (default), ``"uniform"`` or ``"grid"``.
      alpha_grid: the grid values for ``"grid"`` (None: ``0, 0.25, 0.5, 0.75, 1``).
      eps: fixed noise, or None to infer it (``eps ~ Beta(1, 19)``).
      method: ``"nuts"`` or ``"svi"``.
      chains, draws, warmup: NUTS settings (SVI: ``chains * draws`` draws from the guide).
      seed: the one seed every random step derives from.
      progress: show progress bars.
      collapse: integrate alpha_i out (hierarchical) / score counts; False runs the
        straightforward per-step model (hierarchical or uniform only).
      log_likelihood: ``"both"``, ``"participant"``, ``"steps"``, ``"none"`` or ``"auto"``
        (both unless the per-step array would exceed 5e7 values, then participant only).
      svi_steps, learning_rate: SVI optimisation (Adam, warmup-cosine schedule).
      num_nodes: quadrature nodes for the collapsed integrals.
      target_accept_prob: NUTS step-size adaptation target.

    Returns:
      `arviz.InferenceData` in the layout of `coadapt.inference.idata`.
    """
    alpha_grid = bam.DEFAULT_ALPHA_GRID if alpha_grid is None else tuple(float(v) for v in alpha_grid)
    if alpha_prior not in PRIORS:
        raise ValueError(f"unknown alpha_prior {alpha_prior!r} (expected one of: {', '.join(PRIORS)})")
    if method not in ("nuts", "svi"):
        raise ValueError(f"unknown method {method!r} (expected nuts or svi)")
    if not collapse and alpha_prior == "grid":
        raise ValueError("the grid prior is always marginalised exactly; use collapse=True")
    num_p = feats.num_participants
    participant_ids = np.arange(num_p).astype(str) if participant_ids is None else np.asarray(participant_ids)
    session_ids = np.arange(feats.mask.shape[0]).astype(str) if session_ids is None else np.asarray(session_ids)
    if eps is not None:
        values = tuple(map(float, alpha_grid)) if alpha_prior == "grid" else (0.0, 0.5, 1.0)
        bm.check_possible(feats, float(eps), session_ids, alpha_values=values)
    layout = bm.class_layout(feats.num_actions)
    counts = bam.class_counts(feats)
    data = bm.count_data(counts, layout)
    indep_p = bm.merge_counts(counts, layout)[1]  # [P, Gi]
    nodes = bm.quadrature_nodes(num_nodes)
    grid = jnp.asarray(alpha_grid, jnp.float32)
    log_prior = jnp.full(grid.shape, -jnp.log(grid.shape[0]))
    key_fit, key_alpha = jax.random.split(jax.random.PRNGKey(seed))

    # --- sample the latent sites ---------------------------------------------------------
    has_latent = not (alpha_prior == "grid" and eps is not None)
    if not has_latent:
        total = chains * draws
        out = Draws({}, {"diverging": np.zeros((chains, draws), bool)}, np.zeros(0), "exact")
    else:
        if collapse:
            model = partial(bm.bam_counts, layout=layout, alpha_prior=alpha_prior, eps=eps, alpha_grid=tuple(map(float, alpha_grid)), nodes=nodes)
            args = (data,)
        else:
            model = partial(bm.bam_steps, alpha_prior=alpha_prior, eps=eps)
            args = (feats, feats.human_action)
        if method == "nuts":
            out = run_nuts(model, key_fit, *args, chains=chains, draws=draws, warmup=warmup, progress=progress,
                           target_accept_prob=target_accept_prob)
        else:
            out = run_svi(model, key_fit, *args, steps=svi_steps, learning_rate=learning_rate, draws=chains * draws, progress=progress)
    shape = (chains, draws) if out.method != "svi" else (1, chains * draws)
    flat = {name: jnp.asarray(v.reshape((-1,) + v.shape[2:])) for name, v in out.samples.items()}
    num_draws = shape[0] * shape[1]
    eps_d = flat["eps"] if eps is None else jnp.full((num_draws,), float(eps), jnp.float32)

    # --- Rao-Blackwellised alpha draws ---------------------------------------------------
    if "alpha" in flat:
        alpha_d = flat["alpha"]
    elif alpha_prior == "hierarchical":
        alpha_d = conditional.beta_conditional_draws(key_alpha, flat["alpha_mean"], flat["alpha_concentration"], eps_d,
                                                     data.rows, data.row_of_participant, layout, nodes)
    else:
        alpha_d, _ = conditional.grid_conditional_draws(key_alpha, eps_d, data.rows, data.row_of_participant, layout, grid, log_prior)

    posterior = {"alpha": np.asarray(alpha_d).reshape(shape + (num_p,))}
    if not np.isfinite(posterior["alpha"]).all():
        raise RuntimeError("internal error: non-finite alpha draws; please report with the seed and data")
    if eps is None:
        posterior["eps"] = np.asarray(eps_d).reshape(shape)
    if alpha_prior == "hierarchical":
        posterior["alpha_mean"] = np.asarray(flat["alpha_mean"]).reshape(shape)
        posterior["alpha_concentration"] = np.asarray(flat["alpha_concentration"]).reshape(shape)

    # --- log-likelihoods -------------------------------------------------------------------
    mask = np.asarray(feats.mask)
    step_index = np.flatnonzero(mask.reshape(-1))
    if log_likelihood == "auto":
        log_likelihood = "both" if num_draws * len(step_index) <= 5e7 else "participant"
    ll = {}
    if log_likelihood in ("both", "steps"):
        ll["human_action"] = np.asarray(_step_log_lik(alpha_d, eps_d, feats, jnp.asarray(step_index))).reshape(shape + (-1,))
    if log_likelihood in ("both", "participant"):
        hyper = (flat.get("alpha_mean"), flat.get("alpha_concentration"))
        by_p = participant_log_lik(alpha_prior, hyper, eps_d, data, indep_p, layout, nodes, grid, log_prior)
        ll["by_participant"] = np.asarray(by_p).reshape(shape + (num_p,))

    s_idx, t_idx = np.divmod(step_index, mask.shape[1])
    attrs = {"model": "bam", "k": int(k), "alpha_prior": alpha_prior, "method": out.method, "collapsed": int(collapse),
             "eps_fixed": float("nan") if eps is None else float(eps), "alpha_grid": np.asarray(alpha_grid, np.float64),
             "seed": int(seed), "log_likelihood": log_likelihood, "num_nodes": int(num_nodes)}
    stats = {k_: v.reshape(shape) for k_, v in out.stats.items()}
    return idata_mod.build(
        posterior,
        participant_ids=participant_ids,
        sample_stats=stats,
        losses=out.losses,
        log_likelihood=ll,
        observed={"human_action": np.asarray(feats.human_action).reshape(-1)[step_index]},
        constant={
            "step_session": session_ids[s_idx].astype(str),
            "step_participant": participant_ids[np.asarray(feats.participant)[s_idx]].astype(str),
            "step_t": t_idx.astype(np.int64),
            "class_counts": np.asarray(counts),
        },
        attrs=attrs,
    )


def _step_log_lik(alpha_d, eps_d, feats, step_index):
    """``[D, N]`` per-step log-likelihood of the real steps, for every draw."""
    one = lambda args: bam.log_likelihood_steps(args[0], args[1], feats).reshape(-1)[step_index]
    return jax.lax.map(one, (alpha_d, eps_d), batch_size=64)


def participant_log_lik(alpha_prior, hyper, eps_d, data: bm.CountData, indep_p, layout, nodes, grid, log_prior):
    """``[D, P]`` log p(participant i's steps | population draw), alpha_i integrated out.

    Hierarchical: by quadrature under Beta(mean, concentration); uniform: under Beta(1, 1);
    grid: exact sum over the grid.
    """
    return _participant_log_lik(alpha_prior, hyper, eps_d, data, jnp.asarray(indep_p), layout, nodes, grid, log_prior)


@partial(jax.jit, static_argnames=("alpha_prior", "layout"))
def _participant_log_lik(alpha_prior, hyper, eps_d, data, indep_p, layout, nodes, grid, log_prior):
    mean_d, conc_d = hyper
    if alpha_prior != "hierarchical":
        mean_d = conc_d = jnp.zeros_like(eps_d)

    def one(args):
        mean, conc, e = args
        if alpha_prior == "hierarchical":
            rows = bm.collapsed_row_log_lik(mean, conc, e, data.rows, layout, nodes)
        elif alpha_prior == "uniform":
            rows = bm.collapsed_row_log_lik(0.5, 2.0, e, data.rows, layout, nodes)
        else:
            rows = bm.grid_row_log_lik(e, data.rows, layout, grid, log_prior)
        fixed = bm.fixed_log_lik(e, bm.CountData(data.rows, data.multiplicity, indep_p, data.row_of_participant), layout)
        return rows[data.row_of_participant] + fixed

    return jax.lax.map(one, (mean_d, conc_d, eps_d), batch_size=16)
