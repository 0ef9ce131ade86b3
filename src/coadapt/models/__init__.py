"""Human models: each a pure `action_probs`, features from logs, a numpyro model, registered by name."""

from coadapt.models import (bam, bam_conditional, bam_hooks, bam_model, habit, habit_hooks, habit_model, quadrature, types_data,
                            types_em, types_hooks, types_mixture, types_policy)
from coadapt.models.registry import HumanModel, Option, get_model, model_names, register_model

register_model(bam_hooks.BAM, overwrite=True)
register_model(types_hooks.TYPES, overwrite=True)
register_model(habit_hooks.HABIT, overwrite=True)

__all__ = ["HumanModel", "Option", "bam", "bam_conditional", "bam_hooks", "bam_model", "get_model", "habit", "habit_hooks", "habit_model", "model_names",
           "quadrature", "register_model", "types_data", "types_em", "types_hooks", "types_mixture", "types_policy"]
