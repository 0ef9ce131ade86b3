"""A certified lower bound of the optimal value for grid solutions: point-based alpha-vector backups.

An alpha vector ``alpha [Y]`` of observed state ``x`` is the value, hidden value by hidden
value, of some conditional plan started in ``x``; so ``max_alpha b . alpha <= V*(x, b)``
for every belief. The set starts from the robot's belief-independent policies (the known-y
optimal policies ``sigma_j`` with their values from `coadapt.planning.mdp.policy_values`,
themselves lower bounds) and is improved by point-based backups at the grid points
(Pineau et al. 2003, as in SARSOP's lower bound): at grid belief ``b_g`` and action ``a``,
each branch ``(k, o)`` picks the best alpha of the successor state ``x'_k`` at the successor
belief among the alphas stored at that belief's interpolation vertices, and

    alpha_a(y) = R(x, a, y) + gamma sum_{k, o, y'} P(k, y', o | x, a, y) alpha_{k, o}(y').

This is the value of the plan "do ``a``, then follow the chosen plan of each branch", so it
is again a lower bound, whichever alphas are chosen. The best ``alpha_a`` at ``b_g``
replaces the stored one when it scores higher there.

The bound is on ``V*``, the optimum; the grid policy's own value is measured by
`coadapt.planning.evaluate_policy`. Together with the grid's upper bound it brackets ``V*``.

Letters: X observed states, G grid points, A actions, K branches, O observations, Y hidden
values, J belief-independent policies, C successor-belief classes.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning import grid as grid_mod
from coadapt.planning.mdp import arrays_only, policy_values
from coadapt.planning.momdp import MOMDP


class AlphaBound(NamedTuple):
    """The alpha vectors of a grid and the lower bound they give.

    Attributes:
      alphas: ``[X, G, Y]`` the alpha vector stored at each observed state and grid point.
      value: ``max_alpha b_0 . alpha`` at the initial state and belief (a lower bound of ``V*``).
      improvement: the last sweep's largest gain at a grid point.
      sweeps: sweeps run.
    """

    alphas: jax.Array
    value: float
    improvement: float
    sweeps: int


def work_per_sweep(m: MOMDP, num_points: int, num_classes: int) -> int:
    """Floats in one sweep's largest intermediates (candidate alphas per class, backed-up alphas per action)."""
    return num_points * m.num_hidden * m.num_states * (2 * num_classes + 2 * m.num_actions)


_UNROLL = 64  # up to this many (class, vertex) or (action, branch, observation) pairs the gathers are unrolled


def _best_successor_alphas(alphas, index, successor_beliefs):
    """``[X, G, Y] -> [C, X, G, Y]``: for each class ``c``, state ``x'`` and grid point ``g``, the
    best alpha of ``x'`` at the successor belief ``b'[c, g]`` among those stored at its
    interpolation vertices ``index[c, g, :]``."""
    num_x, num_g, num_y = alphas.shape
    num_c, _, num_v = index.shape
    if num_c * num_v > _UNROLL:  # one batched gather
        cand = jnp.moveaxis(alphas, 1, 0)[index]  # [C, G, V, X, Y]
        score = jnp.einsum("cgvxy,cgy->cgvx", cand, successor_beliefs)
        best = jnp.take_along_axis(cand, jnp.argmax(score, axis=2)[:, :, None, :, None], axis=2)[:, :, 0]  # [C, G, X, Y]
        return jnp.moveaxis(best, 2, 1)
    flat = jnp.transpose(alphas, (1, 2, 0))  # [G, Y, X]: a grid point's alphas in one contiguous block
    rows_all = flat.reshape(num_g, num_y * num_x)
    out = []
    for c in range(num_c):  # unrolled: scores first (row gathers fused with the dot), then one gather of the winners
        belief = successor_beliefs[c]  # [G, Y]
        scores = []
        for v in range(num_v):
            rows = jnp.take(rows_all, index[c, :, v], axis=0, mode="clip").reshape(num_g, num_y, num_x)
            scores.append(sum(rows[:, y] * belief[:, y, None] for y in range(num_y)))  # [G, X]
        vertex = index[c][jnp.arange(num_g)[:, None], jnp.argmax(jnp.stack(scores), axis=0)]  # [G, X] the winning grid point
        out.append(flat[vertex[:, None, :], jnp.arange(num_y)[None, :, None], jnp.arange(num_x)[None, None, :]])  # [G, Y, X]
    return jnp.transpose(jnp.stack(out), (0, 3, 1, 2))  # [C, X, G, Y]


def _backed_up(chosen, succ, classes, joint, reward, discount):
    """``[X, A, G, Y]``: ``R(x, a) + gamma sum_{k, o} P(k, y', o | x, a, .) chosen[class, x'_k, g]``."""
    num_c, num_x, num_g, num_y = chosen.shape
    _, num_a, num_k, num_o = classes.shape
    if num_a * num_k * num_o > _UNROLL:
        nxt = chosen[classes, succ[..., None]]  # [X, A, K, O, G, Y']
        return reward[:, :, None, :] + discount * jnp.einsum("xakoyz,xakogz->xagy", joint, nxt)
    table = chosen.reshape(num_c * num_x, num_g * num_y)
    out = []
    for a in range(num_a):
        acc = reward[:, a, None, :]
        for k in range(num_k):
            for o in range(num_o):
                rows = jnp.take(table, classes[:, a, k, o] * num_x + succ[:, a, k], axis=0, mode="clip").reshape(num_x, num_g, num_y)
                jt = joint[:, a, k, o]  # [X, Y, Y']
                acc = acc + discount * sum(jt[:, None, :, z] * rows[:, :, z, None] for z in range(num_y))
        out.append(acc)
    return jnp.stack(out, axis=1)


@partial(jax.jit, static_argnames=("max_sweeps",))
def _alpha_iteration(succ, classes, index, successor_beliefs, points, joint, reward, terminal, discount, start, tol,
                     max_sweeps: int):
    def body(carry):
        alphas, _, i = carry
        new = _backed_up(_best_successor_alphas(alphas, index, successor_beliefs), succ, classes, joint, reward, discount)
        score = jnp.einsum("xagy,gy->xag", new, points)
        new = jnp.take_along_axis(new, jnp.argmax(score, axis=1)[:, None, :, None], axis=1)[:, 0]  # [X, G, Y]
        gain = jnp.max(score, axis=1) - jnp.einsum("xgy,gy->xg", alphas, points)
        better = (gain > 0) & ~terminal[:, None]
        return jnp.where(better[..., None], new, alphas), jnp.max(jnp.where(better, gain, 0.0)), i + 1

    inf = jnp.asarray(jnp.inf, start.dtype)
    return jax.lax.while_loop(lambda c: (c[1] > tol) & (c[2] < max_sweeps), body, (start, inf, 0))


def grid_lower_bound(m: MOMDP, grid, joint: np.ndarray, policies, tol: float = 1e-9, max_sweeps: int = 5000) -> AlphaBound:
    """Point-based alpha-vector backups on ``grid`` (a `BeliefGrid`) until no grid point gains more than ``tol``.

    Runs in float64 whatever the solve's dtype: in float32 the rounding of a few hundred
    backups can lift the bound above the optimum by a few parts in a million.

    Args:
      m: the MOMDP.
      grid: the `coadapt.planning.solve.BeliefGrid` of the solution.
      joint: float ``[X, A, K, O, Y, Y']`` ``P(k, y', o | x, a, y)``.
      policies: int ``[J, X]`` belief-independent policies whose values start the alphas.

    Example:
      >>> from coadapt.planning import solve, tiger_momdp
      >>> sol = solve(tiger_momdp(), resolution=100, progress=False)
      >>> round(sol.lower_bound, 1), round(sol.upper_bound, 1)   # the optimum, 19.37, lies between
      (19.4, 19.4)
    """
    with jax.enable_x64(True):
        return _grid_lower_bound(m, grid, joint, policies, tol, max_sweeps)


def _grid_lower_bound(m, grid, joint, policies, tol, max_sweeps):
    f64 = lambda a: jnp.asarray(np.asarray(a, np.float64))
    m = arrays_only(m)._replace(branch_prob=f64(m.branch_prob), observation=f64(m.observation), reward=f64(m.reward),
                                discount=f64(m.discount), initial_belief=f64(m.initial_belief),
                                hidden_transition=None if m.hidden_transition is None else f64(m.hidden_transition))
    commit = policy_values(m, jnp.asarray(policies), tol=1e-11, max_sweeps=100_000)  # [J, X, Y], from below
    points = f64(grid.points)
    successor_beliefs = jnp.asarray(grid_mod.successor_beliefs(grid.points, grid.matrices))  # [C, G, Y']
    best_j = jnp.argmax(jnp.einsum("jxy,gy->jxg", commit, points), axis=0)  # [X, G] the best policy at each point
    start = jnp.moveaxis(commit, 0, 1)[jnp.arange(m.num_states)[:, None], best_j]  # [X, G, Y]
    start = jnp.where(m.terminal[:, None, None], 0.0, start)
    alphas, gain, sweeps = _alpha_iteration(
        m.successor, jnp.asarray(grid.classes), jnp.asarray(grid.index), successor_beliefs, points, f64(joint), m.reward,
        m.terminal, m.discount, start, jnp.asarray(tol, jnp.float64), max_sweeps=max_sweeps)
    x0, b0 = int(m.initial_state), m.initial_belief
    value = max(float(jnp.max(alphas[x0] @ b0)), float(jnp.max(commit[:, x0] @ b0)))
    return AlphaBound(alphas, value, float(gain), int(sweeps))
