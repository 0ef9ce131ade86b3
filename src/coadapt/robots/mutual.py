"""The Mutual-adaptation robot: the BAM MOMDP policy, tracking its belief over alpha.

The robot keeps ``x``, the MOMDP's observed state (world state and BAM history), and the
policy's belief state. After each step it updates the belief exactly with the human's
action (the branch of the step) and moves ``x`` along ``successor[x, a_r, a_h]``.
"""

from __future__ import annotations

import jax.numpy as jnp

from coadapt.tasks.simulate import RobotPolicy


def mutual_robot(task, solution=None, momdp=None, *, k: int = 3, alpha_grid=None, eps: float = 0.05, prior=None,
                 carry_belief: bool = True) -> RobotPolicy:
    """The MOMDP robot of the BAM paper as a `coadapt.tasks.RobotPolicy`.

    Args:
      task: the `Task` (table carrying).
      solution: a `coadapt.planning.Solution` of ``momdp`` (solved here when ``None``).
      momdp: the `bam_momdp` it solves (built here from ``k, alpha_grid, eps, prior`` when ``None``).
      carry_belief: keep the belief over alpha from one session to the next (the history
        and the observed state restart each session either way).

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
    from coadapt.planning import bam_momdp, solution_policy, solve
    from coadapt.models.bam import DEFAULT_ALPHA_GRID

    if momdp is None:
        momdp = bam_momdp(task, k=k, alpha_grid=DEFAULT_ALPHA_GRID if alpha_grid is None else alpha_grid, eps=eps, prior=prior)
    if solution is None:
        solution = solve(momdp, progress=False)
    policy = solution_policy(solution, momdp)
    succ = jnp.asarray(momdp.successor)
    x0 = jnp.asarray(momdp.initial_state, jnp.int32)

    def start(state):
        _, belief = state
        return x0, policy.start(belief if carry_belief else policy.init())

    def update(state, x, a_r, a_h):
        x_m, belief = state
        return succ[x_m, a_r, a_h], policy.update(belief, x_m, a_r, a_h, 0)

    return RobotPolicy(
        init=lambda key: (x0, policy.init()),
        start=start,
        act=lambda state, x, key: policy.act(state[1], state[0]),
        update=update,
    )
