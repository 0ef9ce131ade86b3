"""The Mutual-adaptation robot: the BAM MOMDP policy, tracking its belief over alpha.

The robot keeps ``x``, the MOMDP's observed state (world state and BAM history), and the
policy's belief state. After each step it updates the belief exactly with the human's
action (the branch of the step) and moves ``x`` along ``successor[x, a_r, a_h]``.

Its functions are module-level, wrapped in `jax.tree_util.Partial` around the planner's
`Policy` (itself a pytree of arrays), so a freshly built robot for a MOMDP of the same
shapes does not recompile `coadapt.tasks.rollout`.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.tree_util import Partial

from coadapt.planning.policy import Policy, is_impossible
from coadapt.tasks.simulate import RobotPolicy


def _init(x0, policy: Policy, key):
    return x0, policy.init()


def _start_keeping_belief(x0, policy: Policy, state):
    return x0, policy.start(state[1])


def _start_afresh(x0, policy: Policy, state):
    return x0, policy.start(policy.init())


def _act(policy: Policy, state, x, key):
    x_m, belief = state
    return policy.act(belief, x_m)


def _update(successor, policy: Policy, state, x, a_r, a_h):
    x_m, belief = state
    return successor[x_m, a_r, a_h], policy.update(belief, x_m, a_r, a_h, 0)


def _impossible(state):
    return is_impossible(state[1])


def mutual_robot(task, solution=None, momdp=None, *, k: int = 3, alpha_grid=None, eps: float = 0.05, prior=None,
                 carry_belief: bool = True) -> RobotPolicy:
    """The MOMDP robot of the BAM paper as a `coadapt.tasks.RobotPolicy`.

    Args:
      task: the `Task` (table carrying).
      solution: a `coadapt.planning.Solution` of ``momdp`` (solved here when ``None``).
      momdp: the `bam_momdp` it solves (built here from ``k, alpha_grid, eps, prior`` when ``None``).
      carry_belief: keep the belief over alpha from one session to the next (the history
        and the observed state restart each session either way).

    Its state's belief becomes impossible (``RobotPolicy.impossible``) when the person takes
    an action its model gives probability zero (e.g. planned with ``eps = 0``); `simulate`
    then raises `coadapt.errors.ImpossibleObservation`.

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying, simulate
      >>> from coadapt.models import bam
      >>> task = table_carrying()
      >>> robot = mutual_robot(task)
      >>> people = bam.Params.create(alpha=[0.0, 1.0], eps=0.0, preferred_mode=task.preferred_mode)
      >>> _, out = simulate(task, robot, bam.human_policy(task, k=3), people, jax.random.PRNGKey(0))
      >>> out.final_state.tolist()   # complies with the stubborn one, leads the adaptive one
      [[0], [10]]
    """
    from coadapt.models.bam import DEFAULT_ALPHA_GRID
    from coadapt.planning import bam_momdp

    if momdp is None:
        momdp = bam_momdp(task, k=k, alpha_grid=DEFAULT_ALPHA_GRID if alpha_grid is None else alpha_grid, eps=eps, prior=prior)
    return belief_robot(momdp, solution, carry_belief=carry_belief)


def belief_robot(momdp, solution=None, *, carry_belief: bool = True) -> RobotPolicy:
    """A robot acting by a MOMDP's solution on its exact belief, for any MOMDP whose branch is
    the human's action (BAM's `bam_momdp`, the habit blend's `coadapt.planning.habit.blend_momdp`).

    Args:
      momdp: the `coadapt.planning.MOMDP`; its ``successor[x, a_r, a_h]`` moves the robot's
        observed state, its belief is updated with branch ``a_h``.
      solution: its `coadapt.planning.Solution` (solved here when ``None``).
      carry_belief: keep the belief from one session to the next.
    """
    from coadapt.planning import solution_policy, solve

    if solution is None:
        solution = solve(momdp, progress=False)
    policy = solution_policy(solution, momdp)
    x0 = jnp.asarray(momdp.initial_state, jnp.int32)
    start = _start_keeping_belief if carry_belief else _start_afresh
    return RobotPolicy(
        init=Partial(_init, x0, policy),
        start=Partial(start, x0, policy),
        act=Partial(_act, policy),
        update=Partial(_update, jnp.asarray(momdp.successor), policy),
        impossible=Partial(_impossible),
    )
