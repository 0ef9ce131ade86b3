"""Planning: MOMDP tables, builders, belief-lattice and belief-grid value iteration,
policies, evaluation, priors from fitted posteriors (file formats in ``planning.formats``).

Typical use::

    from coadapt.tasks import table_carrying
    from coadapt.planning import bam_momdp, solve, solution_policy, evaluate_exact
    m = bam_momdp(table_carrying(), k=3)
    sol = solve(m)                    # certified bounds: sol.lower_bound <= V* <= sol.upper_bound
    policy = solution_policy(sol, m)  # acts on exact beliefs

Large beliefs (RockSample, Tag, files with dozens of hidden states) go to point-based value
iteration (``solve(m, method="point", time_limit=60)``, `alpha_policy` for its policy).
"""

from coadapt.planning.baselines import bam_baselines, fixed_actions, follow_actions
from coadapt.planning.builders import BamStates, bam_momdp, bam_states, state_index, tiger_momdp
from coadapt.planning.evaluate import PolicyValue, evaluate_exact, evaluate_on_lattice, evaluate_policy, horizon_for
from coadapt.planning.grid import grid_points, interpolate, num_grid_points
from coadapt.planning.lattice import Lattice, find_lattice
from coadapt.planning.mdp import MDPValues, mdp_values, policy_values
from coadapt.planning.momdp import MOMDP, validate_momdp
from coadapt.planning.policy import (
    Policy,
    PolicyState,
    belief_update,
    fixed_policy,
    grid_policy,
    lattice_policy,
    make_step,
    qmdp_policy,
    replay_beliefs,
    solution_policy,
)
from coadapt.planning.prior import prior_from_posterior
from coadapt.planning.solve import BeliefGrid, Solution, belief_grid, default_cap, grid_estimate, solve
from coadapt.planning.point_based import PointBounds, alpha_policy  # the solver itself: solve(method="point")
from coadapt.planning.classic import rocksample_momdp, tag_momdp

__all__ = [
    "MOMDP",
    "validate_momdp",
    "BamStates",
    "bam_momdp",
    "bam_states",
    "state_index",
    "tiger_momdp",
    "rocksample_momdp",
    "tag_momdp",
    "Solution",
    "BeliefGrid",
    "Lattice",
    "solve",
    "default_cap",
    "grid_estimate",
    "PointBounds",
    "alpha_policy",
    "belief_grid",
    "find_lattice",
    "grid_points",
    "interpolate",
    "num_grid_points",
    "MDPValues",
    "mdp_values",
    "policy_values",
    "Policy",
    "PolicyState",
    "belief_update",
    "lattice_policy",
    "grid_policy",
    "qmdp_policy",
    "fixed_policy",
    "solution_policy",
    "make_step",
    "replay_beliefs",
    "PolicyValue",
    "evaluate_policy",
    "evaluate_exact",
    "evaluate_on_lattice",
    "horizon_for",
    "prior_from_posterior",
    "bam_baselines",
    "fixed_actions",
    "follow_actions",
]
