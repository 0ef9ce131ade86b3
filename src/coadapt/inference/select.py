"""Model selection: fit a model for each value of one option and keep one by PSIS-LOO.

``coadapt fit types --k-max 6`` is `fit_selected` over ``num_types = 1 .. 6``; any registered
model whose `HumanModel.select` names an option gets the same. One criterion for all:

* **PSIS-LOO over participants** (`arviz.loo` on the ``log_likelihood`` group, whose unit is
  one person under the registry's contract): ``elpd_loo`` estimates how well the model
  predicts a *new participant's* demonstrations, which is the use the fitted types are put
  to (infer a new user's type). Unlike the marginal likelihood it does not hinge on the
  Dirichlet concentrations of the ``V x V`` transition rows, and unlike BIC it accounts for
  the posterior, not a point estimate. It is reported for every value tried, with its
  standard error and the largest Pareto k.
* **Parsimony**: the chosen value is the *smallest* whose ``elpd_loo`` the data cannot tell
  from the best's: behind it by less than ``max(4, 2 dse)``, with ``dse`` the standard error
  of the difference (`arviz.compare`). Types beyond the true number are empty and predict
  about as well as the true model, so the best ``elpd_loo`` among them is noise; differences
  under 4 nats are small, and their standard errors unreliable (Sivula et al., 2022, on the
  uncertainty of LOO differences), hence the floor.

Each fit's convergence and Pareto-k warnings are collected into the table instead of being
raised once per value; the chosen fit's are raised again (`ConvergenceWarning`, and
`CriterionWarning` when a Pareto k of a fit near the choice exceeds 0.7).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import arviz as az
import numpy as np
import pandas as pd

from coadapt.errors import ConvergenceWarning, CriterionWarning, InputError
from coadapt.inference import idata as idata_mod
from coadapt.inference.fit import fit
from coadapt.models.registry import get_model

PARETO_K_MAX = 0.7


class Selection(NamedTuple):
    """The result of `fit_selected`.

    Attributes:
      chosen: the value kept.
      option: the option selected over (e.g. ``"num_types"``).
      table: one row per value (index: the value): ``elpd_loo``, ``se``, ``p_loo``,
        ``elpd_diff`` and ``dse`` (to the best), ``pareto_k_max``, ``converged``, ``chosen``.
      fits: value -> `arviz.InferenceData`.
    """

    chosen: object
    option: str
    table: pd.DataFrame
    fits: dict

    @property
    def best(self):
        """The chosen fit."""
        return self.fits[self.chosen]

    def criterion(self) -> dict:
        """``{str(value): elpd_loo}`` for every value tried (higher is better)."""
        return {str(v): float(e) for v, e in self.table["elpd_loo"].items()}


def loo_table(fits: dict) -> pd.DataFrame:
    """PSIS-LOO of each fit and the differences to the best (`arviz.compare`), by key.

    Example:
      >>> import numpy as np
      >>> from coadapt.inference.idata import build
      >>> rng = np.random.default_rng(0)
      >>> fits = {k: build({"x": rng.normal(size=(2, 200))}, participant_ids=np.arange(5).astype(str),
      ...                  log_likelihood=rng.normal(-k, 0.1, size=(2, 200, 5))) for k in (1, 2)}
      >>> t = loo_table(fits)
      >>> float(t.loc[1, "elpd_diff"]), bool(t.loc[2, "elpd_diff"] > 4)
      (0.0, True)
    """
    rows = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # high Pareto k: kept in the table
        for key, post in fits.items():
            loo = az.loo(post, pointwise=True)
            rows[key] = {"elpd_loo": float(loo["elpd_loo"]), "se": float(loo["se"]), "p_loo": float(loo["p_loo"]),
                         "pareto_k_max": float(np.max(loo["pareto_k"].values))}
        compared = az.compare(fits, ic="loo") if len(fits) > 1 else None
    table = pd.DataFrame.from_dict(rows, orient="index")
    if compared is None:
        table["elpd_diff"], table["dse"] = 0.0, 0.0
    else:
        table["elpd_diff"] = [float(compared.loc[k, "elpd_diff"]) for k in table.index]
        table["dse"] = [float(compared.loc[k, "dse"]) for k in table.index]
    return table


PARSIMONY_NATS = 4.0


def parsimonious(table: pd.DataFrame):
    """The smallest index whose ``elpd_loo`` is behind the best by less than ``max(4, 2 dse)`` (module docstring).

    Example:
      >>> import pandas as pd
      >>> t = pd.DataFrame({"elpd_loo": [-570.7, -459.1, -458.6], "dse": [8.0, 0.4, 0.0]}, index=[1, 2, 3])
      >>> parsimonious(t)
      2
    """
    best = table["elpd_loo"].max()
    margin = np.maximum(PARSIMONY_NATS, 2 * table["dse"])
    close = table.index[table["elpd_loo"] > best - margin]
    return min(close)


def fit_selected(sessions, task, model: str, *, over: str | None = None, values=None, k_max: int | None = None,
                 **fit_kwargs) -> Selection:
    """Fit ``model`` for each value of option ``over`` and keep one by PSIS-LOO (module docstring).

    Args:
      sessions, task: the logs.
      model: a registered model name.
      over: the option (default: the model's `HumanModel.select` option).
      values: the values to try (default ``1 .. k_max``).
      k_max: the largest value (default: the model's `HumanModel.select` default).
      **fit_kwargs: passed to `coadapt.inference.fit` for every value (sampler settings, seed,
        the model's other options).

    Returns:
      A `Selection`; its chosen fit carries the criterion in its attrs
      (``selected_over``, ``criterion``, ``criterion_values``, ``criterion_keys``).

    Example:
      >>> import jax
      >>> from coadapt.tasks import get_task, simulate_demonstrations
      >>> task = get_task("place-and-drill")
      >>> logs, _ = simulate_demonstrations(task, ["efficient", "safe"] * 4, jax.random.PRNGKey(0), 3)
      >>> import warnings
      >>> with warnings.catch_warnings():
      ...     warnings.simplefilter("ignore")  # 8 people are too few for PSIS-LOO: it warns of its Pareto k
      ...     sel = fit_selected(logs, task, "types", k_max=2, method="svi", svi_steps=500, draws=200, progress=False)
      >>> sel.chosen, sorted(sel.criterion()), list(sel.table.columns[:2])
      (2, ['1', '2'], ['elpd_loo', 'se'])
    """
    spec = get_model(model)
    if over is None:
        if spec.select is None:
            raise InputError(f"model {model!r} has no option to select over (HumanModel.select); pass over=...")
        over = spec.select[0]
    if values is None:
        k_max = spec.select[2] if k_max is None and spec.select is not None else k_max
        if not isinstance(k_max, (int, np.integer)) or k_max < 1:
            raise InputError(f"k_max={k_max!r}: a positive integer expected")
        values = range(1, int(k_max) + 1)
    values = list(values)
    if not values:
        raise InputError("fit_selected: no values to try")
    if over in fit_kwargs:
        raise InputError(f"fit_selected: {over!r} is what is selected over; do not pass it")
    pad = spec.select[3] if spec.select is not None and spec.select[0] == over else None
    if pad is not None:  # every value in one compiled sampler (e.g. type slots)
        fit_kwargs = {**fit_kwargs, pad: max(values)}
    fits, problems = {}, {}
    for value in values:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            fits[value] = fit(sessions, task, model, **{over: value}, **fit_kwargs)
        problems[value] = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
        for w in caught:
            if not issubclass(w.category, ConvergenceWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    table = loo_table(fits)
    table["converged"] = [bool(fits[v].posterior.attrs.get("converged", 1)) for v in table.index]
    chosen = parsimonious(table)
    table["chosen"] = [v == chosen for v in table.index]
    table.index.name = over
    best = fits[chosen]
    idata_mod.set_attrs(best, selected_over=over, criterion="elpd_loo (PSIS-LOO over participants); the smallest value within max(4, 2 dse) of the best",
                        criterion_keys=np.asarray(table.index, np.float64),
                        criterion_values=np.asarray(table["elpd_loo"], np.float64),
                        criterion_se=np.asarray(table["se"], np.float64))
    for message in problems[chosen]:
        warnings.warn(message, ConvergenceWarning, stacklevel=2)
    near = table[table["elpd_loo"] >= table["elpd_loo"].max() - 2 * table["dse"] - 1e-12]
    if (near["pareto_k_max"] > PARETO_K_MAX).any():
        bad = ", ".join(f"{over}={v} (k = {k:.2f})" for v, k in near["pareto_k_max"].items() if k > PARETO_K_MAX)
        warnings.warn(f"PSIS-LOO may be unreliable for {bad}: Pareto k above {PARETO_K_MAX}; "
                      f"the choice of {over} may rest on a poor estimate (more participants, or K-fold CV)",
                      CriterionWarning, stacklevel=2)
    return Selection(chosen, over, table, fits)
