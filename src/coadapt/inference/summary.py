"""Summaries and convergence checks of a fit, with `arviz.summary`'s columns.

`summary` returns a table (it prints nothing); `convergence` says whether the draws can be
trusted and names the worst parameters; `fit` warns with `coadapt.errors.ConvergenceWarning`
when they cannot. Everything is vectorised over parameters (arviz loops over them in
Python: ~30 s for 10,000 participants' alphas).
"""

from __future__ import annotations

import collections
import os
import weakref

import numpy as np
import pandas as pd

from coadapt.inference import diagnostics as dg

RHAT_MAX = 1.01
ESS_MIN = 400


CHUNK_VALUES = 2**19
"""Draws x elements summarised by one task: small enough to stay in cache through the
diagnostics' passes (measured at 100,000 participants x 2,000 draws: 23 s against 31 s
for 2**22 on 2 cores)."""

READ_VALUES = 2**23
"""Draws x elements read at once from a file-backed posterior, in whole HDF5 chunks
(`coadapt.inference.output.NetcdfWriter` writes 4,096 participants to a chunk)."""

FILE_CHUNK = 4096


def _chunks(idata, var_names=None):
    """``(row labels, [chain, draw, R] float64 draws)`` of the posterior, a bounded chunk at a time.

    A variable with extra dims is cut along its first one. It is read a few thousand
    elements at a time (whole HDF5 chunks: reading a thin slice of a chunk decodes all of it)
    and summarised `CHUNK_VALUES` at a time.
    """
    post = idata.posterior
    draws = int(post.sizes["chain"] * post.sizes["draw"])
    for name in var_names or list(post.data_vars):
        var = post[name]
        extra = var.dims[2:]
        if not extra:
            yield [name], np.asarray(var.values, np.float64).reshape(var.shape[:2] + (1,))
            continue
        inner = int(np.prod([var.sizes[d] for d in extra[1:]], dtype=np.int64))
        per = max(draws * inner, 1)
        step = max(1, CHUNK_VALUES // per)
        read = max(step, READ_VALUES // per // FILE_CHUNK * FILE_CHUNK)
        labels = [np.asarray(var[d].values).astype(str) for d in extra]
        size = var.sizes[extra[0]]
        for first in range(0, size, read):
            block = np.asarray(var.isel({extra[0]: slice(first, first + read)}).values)
            last = min(first + read, size)
            for start in range(first, last, step):
                end = min(start + step, last)
                grids = np.meshgrid(labels[0][start:end], *labels[1:], indexing="ij")
                names = [f"{name}[{','.join(parts)}]" for parts in zip(*[g.ravel() for g in grids])]
                x = np.asarray(block[:, :, start - first:end - first], np.float64)
                yield names, x.reshape(x.shape[:2] + (-1,))


def is_mcmc(idata) -> bool:
    """True when the draws are Markov chains (R-hat and ESS mean something)."""
    return idata.posterior.attrs.get("method", "nuts") not in ("svi", "exact")


_TABLES: dict = {}


def summary(idata, *, var_names=None, hdi_prob: float = 0.94) -> pd.DataFrame:
    """Mean, sd, HDI, MCSE, bulk and tail ESS and R-hat of every posterior element.

    Rows are named as in `arviz.summary`: ``eps``, ``alpha[p0001]`` (the coordinate labels
    of every non-sample dimension). Columns: ``mean, sd, hdi_3%, hdi_97%, mcse_mean,
    mcse_sd, ess_bulk, ess_tail, r_hat``; for SVI and exact fits only the first four
    (independent draws from an approximation: MCMC diagnostics do not apply).

    Example:
      >>> import numpy as np
      >>> from coadapt.inference.idata import build
      >>> idata = build({"alpha": np.random.default_rng(0).uniform(size=(2, 100, 3))},
      ...               participant_ids=np.array(["a", "b", "c"]))
      >>> table = summary(idata)
      >>> list(table.index), list(table.columns)[:4]
      (['alpha[a]', 'alpha[b]', 'alpha[c]'], ['mean', 'sd', 'hdi_3%', 'hdi_97%'])
    """
    key = (id(idata), id(idata.posterior), tuple(var_names or ()), hdi_prob)
    if key in _TABLES and _TABLES[key][0]() is idata:
        return _TABLES[key][1].copy()
    table = _summary(idata, var_names, hdi_prob)
    remember(idata, table, var_names=var_names, hdi_prob=hdi_prob)
    return table.copy()


def remember(idata, table: pd.DataFrame, *, var_names=None, hdi_prob: float = 0.94) -> None:
    """Keep ``table`` as ``summary(idata)``'s answer while ``idata`` lives (the same draws reopened
    from the file a fit wrote need not be summarised twice)."""
    key = (id(idata), id(idata.posterior), tuple(var_names or ()), hdi_prob)
    try:
        _TABLES[key] = (weakref.ref(idata), table)
        weakref.finalize(idata, _TABLES.pop, key, None)
    except TypeError:  # not weak-referenceable: no memo
        pass


def _summary(idata, var_names, hdi_prob):
    from concurrent.futures import ThreadPoolExecutor

    mcmc = is_mcmc(idata)
    lo, hi = f"hdi_{100 * (1 - hdi_prob) / 2:g}%", f"hdi_{100 * (1 + hdi_prob) / 2:g}%"

    def one(part):
        labels, x = part
        flat = x.reshape(-1, x.shape[-1])
        table = {"mean": flat.mean(0), "sd": flat.std(0, ddof=1)}
        if not mcmc:
            interval = dg.hdi(x, hdi_prob)
            table.update({lo: interval[:, 0], hi: interval[:, 1]})
            return labels, table
        d = dg.summary_diagnostics(x, hdi_prob)
        table.update({lo: d["hdi"][:, 0], hi: d["hdi"][:, 1]})
        const = np.ptp(flat, axis=0) == 0  # fixed values: perfectly mixed, not NaN
        table["mcse_mean"] = np.where(const, 0.0, d["mcse_mean"])
        table["mcse_sd"] = np.where(const, 0.0, d["mcse_sd"])
        table["ess_bulk"] = np.where(const, flat.shape[0], d["ess_bulk"])
        table["ess_tail"] = np.where(const, flat.shape[0], d["ess_tail"])
        table["r_hat"] = np.where(const, 1.0, d["r_hat"]) if x.shape[0] > 1 else np.full(len(labels), np.nan)
        return labels, table

    # numpy's sorts, sums and FFTs release the GIL: chunks run on every core, a bounded number
    # in flight (the next ones are read while these are summarised)
    workers = min(4, os.cpu_count() or 1)
    parts, pending = [], collections.deque()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for part in _chunks(idata, var_names):
            pending.append(pool.submit(one, part))
            while len(pending) > 2 * workers:
                parts.append(pending.popleft().result())
        parts.extend(f.result() for f in pending)
    if not parts:
        columns = ["mean", "sd", lo, hi] + (["mcse_mean", "mcse_sd", "ess_bulk", "ess_tail", "r_hat"] if mcmc else [])
        return pd.DataFrame({c: [] for c in columns})
    labels = [n for names, _ in parts for n in names]
    return pd.DataFrame({c: np.concatenate([t[c] for _, t in parts]) for c in parts[0][1]}, index=labels)


def convergence(idata, table: pd.DataFrame | None = None, *, rhat_max: float = RHAT_MAX, ess_min: float = ESS_MIN) -> dict:
    """Can the draws be trusted? The checks PyMC and ArviZ users expect, with the worst offenders.

    MCMC: every R-hat at most ``rhat_max`` (needs two chains or more), bulk and tail ESS at
    least ``ess_min``, no divergences. SVI: the ELBO stopped moving (`runners.svi_convergence`).

    Returns:
      ``{"converged": bool, "problems": [str, ...], "divergences": int, "rhat_max": float,
      "ess_bulk_min": float, "ess_tail_min": float}`` (SVI: ``elbo`` and ``elbo_change``
      instead of the MCMC numbers).
    """
    method = idata.posterior.attrs.get("method", "nuts")
    if method == "exact":
        return {"converged": True, "problems": [], "method": method}
    if method == "svi":
        from coadapt.inference.runners import svi_convergence

        losses = idata["svi"]["loss"].values if "svi" in idata.groups() else np.zeros(0)
        out = svi_convergence(losses) if len(losses) >= 4 else {"converged": False}
        problems = [] if out["converged"] else [
            f"the ELBO was still changing at the end of SVI ({out.get('elbo_change', float('nan')):+.3g} over the last "
            f"tenth of the steps, standard error {out.get('elbo_change_se', float('nan')):.2g}): run more --svi-steps"]
        return {**out, "problems": problems, "method": method}
    table = summary(idata) if table is None else table
    problems = []
    divergences = 0
    if "sample_stats" in idata.groups() and "diverging" in idata.sample_stats:
        divergences = int(idata.sample_stats["diverging"].values.sum())
    if divergences:
        problems.append(f"{divergences} divergent transitions")
    chains = idata.posterior.sizes["chain"]

    def worst(column, ascending, bad):
        values = table[column]
        hits = values[bad(values)].sort_values(ascending=ascending)
        if len(hits):
            names = ", ".join(f"{name} ({v:.3g})" for name, v in hits.head(3).items())
            more = f" and {len(hits) - 3} more" if len(hits) > 3 else ""
            return f"{len(hits)} parameters with {column} {'>' if not ascending else '<'} " \
                   f"{rhat_max if column == 'r_hat' else ess_min}: {names}{more}"
        return None

    if chains < 2:
        problems.append("R-hat needs at least two chains")
    else:
        problems.append(worst("r_hat", False, lambda v: ~(v <= rhat_max)))
    problems.append(worst("ess_bulk", True, lambda v: ~(v >= ess_min)))
    problems.append(worst("ess_tail", True, lambda v: ~(v >= ess_min)))
    problems = [p for p in problems if p]
    return {"converged": not problems, "problems": problems, "method": method, "divergences": divergences,
            "rhat_max": float(np.nanmax(table["r_hat"])) if chains > 1 and len(table) else float("nan"),
            "ess_bulk_min": float(np.nanmin(table["ess_bulk"])) if len(table) else float("nan"),
            "ess_tail_min": float(np.nanmin(table["ess_tail"])) if len(table) else float("nan")}


def diagnostics(idata) -> dict:
    """R-hat max, bulk and tail ESS min per posterior variable, and the number of divergences.

    Returns:
      ``{"rhat_max": {var: float}, "ess_bulk_min": {var: float}, "ess_tail_min": {var: float},
      "divergences": int, "draws": int}``.
    """
    table = summary(idata)
    out = {"rhat_max": {}, "ess_bulk_min": {}, "ess_tail_min": {}, "divergences": 0}
    for name in idata.posterior.data_vars:
        rows = table.loc[[i for i in table.index if i == name or i.startswith(name + "[")]]
        out["rhat_max"][name] = float(rows["r_hat"].max()) if "r_hat" in rows else float("nan")
        out["ess_bulk_min"][name] = float(rows["ess_bulk"].min()) if "ess_bulk" in rows else float("nan")
        out["ess_tail_min"][name] = float(rows["ess_tail"].min()) if "ess_tail" in rows else float("nan")
    if "sample_stats" in idata.groups() and "diverging" in idata.sample_stats:
        out["divergences"] = int(idata.sample_stats["diverging"].values.sum())
    out["draws"] = int(idata.posterior.sizes["chain"] * idata.posterior.sizes["draw"])
    return out


def summary_json(idata, table: pd.DataFrame | None = None) -> dict:
    """The summary as a JSON-ready dict: per parameter its statistics, and the convergence report."""
    table = summary(idata) if table is None else table
    report = convergence(idata, table)

    values = table.to_numpy(np.float64)
    cells = np.where(np.isfinite(values), values, np.nan).tolist()  # one conversion, not a row at a time
    columns = list(table.columns)
    parameters = {name: {col: (None if v != v else v) for col, v in zip(columns, row)}
                  for name, row in zip(table.index, cells)}
    return {
        "model": idata.posterior.attrs.get("model"),
        "method": idata.posterior.attrs.get("method"),
        "chains": int(idata.posterior.sizes["chain"]),
        "draws": int(idata.posterior.sizes["draw"]),
        "parameters": parameters,
        **{k: v for k, v in report.items()},
    }
