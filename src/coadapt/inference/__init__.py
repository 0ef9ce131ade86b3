"""Inference: fit human models to logs by NUTS or SVI, compare them, calibrate them."""

from coadapt.inference.bam_fit import fit_bam, fit_features
from coadapt.inference.conditional import beta_conditional_draws, grid_conditional_draws
from coadapt.inference.diagnostics import ess_bulk, rhat
from coadapt.inference.compare import compare_k, null_fit
from coadapt.inference.fit import fit
from coadapt.inference.generic import fit_numpyro
from coadapt.inference.predictive import posterior_predictive, simulate_predictive
from coadapt.inference.sbc import SBCResult, sbc, uniformity
from coadapt.inference.runners import Draws, chain_method, run_nuts, run_svi
from coadapt.inference.summary import diagnostics, summary

__all__ = [
    "Draws", "SBCResult", "beta_conditional_draws", "chain_method", "compare_k", "diagnostics", "ess_bulk", "fit",
    "fit_bam", "fit_features", "fit_numpyro", "grid_conditional_draws", "null_fit", "posterior_predictive", "rhat",
    "run_nuts", "run_svi", "sbc", "simulate_predictive", "summary", "uniformity",
]
