"""Inference: one fit pipeline (NUTS or SVI) for every registered model, diagnostics, LOO, SBC."""

from coadapt.inference.compare import compare_k, null_fit
from coadapt.inference.diagnostics import ess_bulk, ess_tail, hdi, mcse_mean, mcse_sd, rhat
from coadapt.inference.fit import fit, settings
from coadapt.inference.predictive import posterior_predictive, simulate_predictive
from coadapt.inference.runners import Draws, chain_method, run_nuts, run_svi, svi_convergence
from coadapt.inference.sbc import SBCResult, sbc, uniformity
from coadapt.inference.select import Selection, fit_selected, loo_table, parsimonious
from coadapt.inference.summary import convergence, diagnostics, summary, summary_json

__all__ = [
    "Draws", "SBCResult", "Selection", "fit_selected", "loo_table", "parsimonious", "chain_method", "compare_k", "convergence", "diagnostics", "ess_bulk", "ess_tail", "fit",
    "hdi", "mcse_mean", "mcse_sd", "null_fit", "posterior_predictive", "rhat", "run_nuts", "run_svi", "sbc",
    "settings", "simulate_predictive", "summary", "summary_json", "svi_convergence", "uniformity",
]

from coadapt.inference.sbc_types import TypesTruth, invariant_quantities, simulate_types, types_sbc  # noqa: E402

__all__ += ["TypesTruth", "invariant_quantities", "simulate_types", "types_sbc"]

from coadapt.inference.sbc_habit import habit_sbc  # noqa: E402

__all__ += ["habit_sbc"]
