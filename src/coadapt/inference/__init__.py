"""Inference: fit human models to logs by NUTS or SVI, compare them, calibrate them."""

from coadapt.inference.bam_fit import fit_bam, fit_features
from coadapt.inference.conditional import beta_conditional_draws, grid_conditional_draws
from coadapt.inference.diagnostics import ess_bulk, rhat
from coadapt.inference.fit import fit
from coadapt.inference.runners import Draws, chain_method, run_nuts, run_svi
from coadapt.inference.summary import diagnostics, summary

__all__ = [
    "Draws", "beta_conditional_draws", "chain_method", "diagnostics", "ess_bulk", "fit", "fit_bam",
    "fit_features", "grid_conditional_draws", "rhat", "run_nuts", "run_svi", "summary",
]
