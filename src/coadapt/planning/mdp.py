"""The fully observed MDP of a MOMDP: values when the hidden value is known.

``Q_mdp(x, y, a) = R(x, a, y) + gamma sum_k P(k | x, y, a) sum_y' T(y' | x, a, k, y) V_mdp(x'_k, y')``.
For any belief, ``sum_y b(y) V_mdp(x, y) >= V*(x, b)`` (knowing y can only help), so these
values seed every upper bound of the solvers, and they define the QMDP baseline.

Letters: X observed states, Y hidden values, A robot actions, K branches.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning.momdp import MOMDP


class MDPValues(NamedTuple):
    """Values of the fully observed MDP.

    Attributes:
      q: ``[X, A, Y]`` Q values (upper bounds of the optimum where iteration stopped early).
      v: ``[X, Y]`` ``max_a q``.
      residual: ``[]`` the last sup-norm change.
    """

    q: jax.Array
    v: jax.Array
    residual: jax.Array


def arrays_only(m: MOMDP) -> MOMDP:
    """The MOMDP as JAX arrays without its label tuples, so that it can cross a ``jit``
    boundary or be closed over by a traced policy (a model read from a file holds NumPy
    arrays, which traced indices cannot index)."""
    m = m._replace(state_labels=(), action_labels=(), hidden_labels=(), observation_labels=())
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v) if isinstance(v, np.ndarray) else v, m)


def value_bounds(m: MOMDP):
    """``(lo, hi)``: ``min(0, R_min) / (1 - gamma)`` and ``max(0, R_max) / (1 - gamma)``."""
    gamma = jnp.asarray(m.discount, m.reward.dtype)
    return jnp.minimum(m.reward.min(), 0.0) / (1 - gamma), jnp.maximum(m.reward.max(), 0.0) / (1 - gamma)


def _backup(m: MOMDP, v):
    """One Bellman backup of the known-y MDP: ``[X, Y] -> [X, A, Y]``."""
    v_next = v[m.successor]  # [X, A, K, Y']
    if m.hidden_transition is not None:
        v_next = jnp.einsum("xakyz,xakz->xaky", m.hidden_transition, v_next)
    return m.reward + m.discount * jnp.einsum("xaky,xaky->xay", m.branch_prob, v_next)


@partial(jax.jit, static_argnames=("max_sweeps",))
def mdp_values(m: MOMDP, tol: float = 1e-6, max_sweeps: int = 10_000) -> MDPValues:
    """Value iteration on the known-y MDP, from above: every iterate is an upper bound.

    Args:
      m: the MOMDP.
      tol: stop when the sup-norm change is below this.
      max_sweeps: static cap on the sweeps.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> r = mdp_values(arrays_only(tiger_momdp()))
      >>> round(float(r.v[0, 0]), 2)   # open the right door at once, every time
      200.0
    """
    _, hi = value_bounds(m)
    v0 = jnp.where(m.terminal[:, None], 0.0, hi) * jnp.ones((1, m.num_hidden), m.reward.dtype)

    def body(carry):
        v, _, i = carry
        v_new = jnp.where(m.terminal[:, None], 0.0, _backup(m, v).max(axis=1))
        v_new = jnp.minimum(v_new, v)  # monotone from above (exact in exact arithmetic)
        return v_new, jnp.abs(v_new - v).max(), i + 1

    v, res, _ = jax.lax.while_loop(lambda c: (c[1] > tol) & (c[2] < max_sweeps), body, (v0, jnp.asarray(jnp.inf, v0.dtype), 0))
    q = jnp.where(m.terminal[:, None, None], 0.0, _backup(m, v))
    return MDPValues(q, v, res)


@partial(jax.jit, static_argnames=("max_sweeps",))
def worst_values(m: MOMDP, tol: float = 1e-6, max_sweeps: int = 10_000):
    """``[X, Y]`` the known-y MDP's *least* values (min over actions), iterated from below.

    Every policy's value from ``(x, b)`` is at least ``b . worst_values(x)``; each iterate
    is a lower bound of it.
    """
    lo, _ = value_bounds(m)
    v0 = jnp.where(m.terminal[:, None], 0.0, lo) * jnp.ones((1, m.num_hidden), m.reward.dtype)

    def body(carry):
        v, _, i = carry
        v_new = jnp.where(m.terminal[:, None], 0.0, jnp.maximum(_backup(m, v).min(axis=1), v))
        return v_new, jnp.abs(v_new - v).max(), i + 1

    v, _, _ = jax.lax.while_loop(lambda c: (c[1] > tol) & (c[2] < max_sweeps), body, (v0, jnp.asarray(jnp.inf, v0.dtype), 0))
    return v


@partial(jax.jit, static_argnames=("max_sweeps",))
def policy_values(m: MOMDP, policies, tol: float = 1e-6, max_sweeps: int = 10_000):
    """Values of belief-independent policies on the known-y MDP, iterated from below.

    ``V_j(x, y) = R(x, sigma_j(x), y) + gamma sum_k P(k | x, y, sigma_j(x)) V_j(x'_k, y)``
    (with ``T`` when y moves). Each iterate is a lower bound of the policy's value, so
    ``max_j b . V_j(x)`` is a certified lower bound of what a robot that commits to the
    best ``sigma_j`` achieves from ``(x, b)``.

    Args:
      m: the MOMDP.
      policies: int ``[J, X]`` an action per observed state for each policy.

    Returns:
      ``[J, X, Y]`` the values.
    """
    lo, _ = value_bounds(m)
    num_j = policies.shape[0]
    v0 = jnp.where(m.terminal[None, :, None], 0.0, lo) * jnp.ones((num_j, 1, m.num_hidden), m.reward.dtype)
    pick = lambda q, pol: jnp.take_along_axis(q, pol[:, None, None], axis=1)[:, 0]  # [X, A, Y] -> [X, Y]

    def body(carry):
        v, _, i = carry
        v_new = jax.vmap(lambda vj, pol: pick(_backup(m, vj), pol))(v, policies)
        v_new = jnp.where(m.terminal[None, :, None], 0.0, jnp.maximum(v_new, v))
        return v_new, jnp.abs(v_new - v).max(), i + 1

    v, _, _ = jax.lax.while_loop(lambda c: (c[1] > tol) & (c[2] < max_sweeps), body, (v0, jnp.asarray(jnp.inf, v0.dtype), 0))
    return v
