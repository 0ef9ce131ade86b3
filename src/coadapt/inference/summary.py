"""Convergence diagnostics and a printed summary table of a fit."""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd

from coadapt.inference.diagnostics import ess_bulk, rhat

_SCALARS = ("alpha_mean", "alpha_concentration", "eps")


def diagnostics(idata) -> dict:
    """R-hat max, bulk-ESS min per posterior variable, and the number of divergences.

    Returns:
      ``{"rhat_max": {var: float}, "ess_bulk_min": {var: float}, "divergences": int,
      "draws": int}``. R-hat needs at least two chains (NaN otherwise).
    """
    out = {"rhat_max": {}, "ess_bulk_min": {}, "divergences": 0}
    post = idata.posterior
    for name, var in post.data_vars.items():
        x = np.asarray(var.values, np.float64)
        const = np.ptp(x.reshape(x.shape[0] * x.shape[1], -1), axis=0) == 0
        r = rhat(x) if x.shape[0] > 1 else np.full(x.shape[2:], np.nan)
        e = ess_bulk(x)
        r, e = np.where(const.reshape(x.shape[2:]), 1.0, r), np.where(const.reshape(x.shape[2:]), x.shape[0] * x.shape[1], e)
        out["rhat_max"][name] = float(np.max(r)) if np.size(r) and x.shape[0] > 1 else float("nan")
        out["ess_bulk_min"][name] = float(np.min(e))
    if "sample_stats" in idata.groups() and "diverging" in idata.sample_stats:
        out["divergences"] = int(idata.sample_stats["diverging"].values.sum())
    out["draws"] = int(post.sizes["chain"] * post.sizes["draw"])
    return out


def summary(idata, *, max_participants: int = 30, file=sys.stderr, quiet: bool = False) -> pd.DataFrame:
    """Table of posterior mean, sd, 90% interval, R-hat and bulk ESS; printed unless ``quiet``.

    Population parameters get one row each, then one row per participant's ``alpha``
    (the first ``max_participants``, then one ``alpha[all]`` row with the worst R-hat and
    ESS over all participants). The divergence count is printed below the table.

    Example:
      >>> import numpy as np
      >>> from coadapt.inference.idata import build
      >>> idata = build({"alpha": np.random.default_rng(0).uniform(size=(2, 100, 3))},
      ...               participant_ids=np.array(["a", "b", "c"]))
      >>> list(summary(idata, quiet=True).index)
      ['alpha[a]', 'alpha[b]', 'alpha[c]', 'alpha[all]']
    """
    post = idata.posterior
    rows = {}

    def row(x):
        r = rhat(x) if x.shape[0] > 1 else np.full(x.shape[2:], np.nan)
        flat = x.reshape(x.shape[0] * x.shape[1], -1)
        return {
            "mean": flat.mean(0), "sd": flat.std(0), "q5": np.quantile(flat, 0.05, axis=0),
            "q95": np.quantile(flat, 0.95, axis=0), "r_hat": np.reshape(r, -1), "ess_bulk": np.reshape(ess_bulk(x), -1),
        }

    for name in _SCALARS:
        if name in post:
            stats = row(np.asarray(post[name].values, np.float64))
            rows[name] = {k: float(v[0]) for k, v in stats.items()}
    if "alpha" in post:
        alpha = np.asarray(post["alpha"].values, np.float64)
        ids = post["participant"].values
        stats = row(alpha)
        for i in range(min(len(ids), max_participants)):
            rows[f"alpha[{ids[i]}]"] = {k: float(v[i]) for k, v in stats.items()}
        rows["alpha[all]"] = {"mean": float(stats["mean"].mean()), "sd": float(stats["sd"].mean()),
                              "q5": float(stats["q5"].min()), "q95": float(stats["q95"].max()),
                              "r_hat": float(np.nanmax(stats["r_hat"])) if alpha.shape[0] > 1 else float("nan"),
                              "ess_bulk": float(stats["ess_bulk"].min())}
    table = pd.DataFrame.from_dict(rows, orient="index")
    if not quiet:
        divergences = int(idata.sample_stats["diverging"].values.sum()) if "sample_stats" in idata.groups() and "diverging" in idata.sample_stats else 0
        method = idata.posterior.attrs.get("method", "?")
        print(table.to_string(float_format=lambda v: f"{v:.3f}"), file=file)
        print(f"method {method}: {post.sizes['chain']} chains x {post.sizes['draw']} draws, "
              f"{divergences} divergences; alpha[all] = worst R-hat / least ESS over all participants", file=file)
    return table
