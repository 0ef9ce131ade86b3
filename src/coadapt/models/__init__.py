"""Human models: each a pure `action_probs`, features from logs, and numpyro models."""

from coadapt.models import bam, bam_model
from coadapt.models.registry import HumanModel, get_model, model_names, register_model

__all__ = ["HumanModel", "bam", "bam_model", "get_model", "model_names", "register_model"]
