"""Planning: MOMDP tables, belief-grid value iteration, policies, evaluation, file formats."""

from coadapt.planning.momdp import MOMDP, validate_momdp

__all__ = ["MOMDP", "validate_momdp"]
