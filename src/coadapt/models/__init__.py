"""Human models: each a pure `action_probs`, features from logs, and numpyro models."""

from coadapt.models import bam

__all__ = ["bam"]
