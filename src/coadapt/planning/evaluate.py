"""The value of a policy with exact belief tracking: by simulation, and exactly on the lattice.

`evaluate_policy` draws the hidden value from the initial belief and runs episodes
vectorised (``vmap`` over episodes, ``scan`` over steps), accumulating the expected
immediate reward ``R(x, a, y)``; the horizon is long enough that the truncated tail is
below ``tail`` (``gamma ** T * max|V| <= tail``), and that bound widens the interval.
`evaluate_exact` evaluates a lattice policy on its count lattice (the exact belief MDP of
the reachable beliefs), with no sampling at all.

Letters: E episodes, T steps, X observed states, Y hidden values, A actions, N nodes.
"""

from __future__ import annotations

import sys
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning.mdp import arrays_only, mdp_values, value_bounds, worst_values
from coadapt.planning.momdp import MOMDP
from coadapt.planning.policy import Policy
from coadapt.pytrees import join_static, split_static


class PolicyValue(NamedTuple):
    """A policy's value at the initial belief.

    Attributes:
      mean: the estimate.
      ci95: ``(lo, hi)`` 95% interval (normal approximation, widened by the truncated tail).
      stderr: standard error of the mean (0 when exact).
      episodes: episodes simulated (0 when exact).
    """

    mean: float
    ci95: tuple
    stderr: float
    episodes: int


def horizon_for(momdp: MOMDP, tail: float = 1e-4) -> int:
    """Steps ``T`` with ``gamma ** T * max|V| <= tail``."""
    lo, hi = value_bounds(arrays_only(momdp))
    vmax = max(abs(float(lo)), abs(float(hi)), 1e-12)
    return int(np.ceil(np.log(tail / vmax) / np.log(float(momdp.discount))))


@partial(jax.jit, static_argnames=("static", "horizon"))
def _simulate(m: MOMDP, policy_arrays, static, keys, horizon: int):
    policy = join_static(policy_arrays, static)

    def episode(key):
        key_y, key_steps = jax.random.split(key)
        y0 = jax.random.categorical(key_y, jnp.log(m.initial_belief))

        def step(carry, key):
            x, y, state, ret, disc = carry
            key_k, key_y, key_o = jax.random.split(key, 3)
            a = policy.act(state, x)
            ret = ret + disc * m.reward[x, a, y]
            k = jax.random.categorical(key_k, jnp.log(m.branch_prob[x, a, :, y]))
            x_next = m.successor[x, a, k]
            if m.hidden_transition is not None:
                y_next = jax.random.categorical(key_y, jnp.log(m.hidden_transition[x, a, k, y]))
            else:
                y_next = y
            o = jax.random.categorical(key_o, jnp.log(m.observation[x_next, a, y_next]))
            state = policy.update(state, x, a, k, o)
            return (x_next, y_next, state, ret, disc * m.discount), None

        carry0 = (m.initial_state, y0, policy.start(policy.init()), jnp.zeros((), m.reward.dtype), jnp.ones((), m.reward.dtype))
        (_, _, _, ret, _), _ = jax.lax.scan(step, carry0, jax.random.split(key_steps, horizon))
        return ret

    return jax.vmap(episode)(keys)


def evaluate_policy(momdp: MOMDP, policy: Policy, key, num_episodes: int = 4096, horizon: int | None = None,
                    tail: float = 1e-4, time_limit: float | None = None, progress: bool = False,
                    label: str = "evaluate") -> PolicyValue:
    """The value of ``policy`` at the initial belief, by vectorised simulation.

    Args:
      momdp: the model.
      policy: a `Policy` (e.g. `solution_policy(sol, m)`, `qmdp_policy(m)`).
      key: PRNG key.
      num_episodes: E.
      horizon: T (default: `horizon_for(momdp, tail)`).
      tail: bound on the truncated discounted tail, added to the interval.
      time_limit: seconds after which no further batch of episodes is started (None: all
        ``num_episodes`` in one call). Episode ``e`` always uses the ``e``-th of
        ``split(key, num_episodes)``, so a run cut short is a prefix of the full one. A
        policy that looks ahead over a large belief (the grid policy on 60 hidden values)
        costs seconds an episode; without a limit 16,384 of them would run for hours.
      progress: a line on stderr after each batch that took more than a few seconds.

    Returns:
      A `PolicyValue` with a 95% interval; its ``episodes`` are those simulated.

    Example:
      >>> import jax
      >>> from coadapt.planning.builders import tiger_momdp
      >>> from coadapt.planning.policy import qmdp_policy
      >>> v = evaluate_policy(tiger_momdp(), qmdp_policy(tiger_momdp()), jax.random.PRNGKey(0), 256)
      >>> v.ci95[0] < v.mean < v.ci95[1]
      True
    """
    horizon = horizon_for(momdp, tail) if horizon is None else int(horizon)
    lo, hi = value_bounds(arrays_only(momdp))
    tail = float(momdp.discount) ** horizon * max(abs(float(lo)), abs(float(hi)))
    arrays, static = split_static(policy)  # a freshly built policy of the same shapes compiles nothing
    keys = jax.random.split(key, int(num_episodes))
    model = arrays_only(momdp)
    if time_limit is None:
        returns = np.asarray(_simulate(model, arrays, static, keys, horizon), np.float64)
    else:
        returns = _batched(model, arrays, static, keys, horizon, float(time_limit), progress, label)
    mean = float(returns.mean())
    se = float(returns.std(ddof=1) / np.sqrt(len(returns))) if len(returns) > 1 else float("inf")
    return PolicyValue(mean, (mean - 1.96 * se - tail, mean + 1.96 * se + tail), se, int(len(returns)))


FIRST_BATCH, BATCH = 16, 1024
"""Episodes per call of a time-limited evaluation: small batches first (the first call
compiles, the second measures an episode's cost), then batches of `BATCH` where one takes
under a few seconds. Two batch sizes: at most two compilations."""


def _batched(model, arrays, static, keys, horizon, time_limit, progress, label):
    total, start, done, parts = keys.shape[0], time.perf_counter(), 0, []
    size, calls = min(FIRST_BATCH, total), 0
    while done < total:
        batch = keys[done:done + size]
        if batch.shape[0] < size:  # the last batch padded to the compiled size, the padding dropped
            batch = jnp.concatenate([batch, keys[: size - batch.shape[0]]])
        began = time.perf_counter()
        parts.append(np.asarray(_simulate(model, arrays, static, batch, horizon), np.float64)[: total - done])
        took, calls = time.perf_counter() - began, calls + 1
        done += parts[-1].shape[0]
        elapsed = time.perf_counter() - start
        if progress and elapsed > 2.0:
            print(f"[{label}] {done}/{total} episodes ({elapsed:.1f} s)", file=sys.stderr, flush=True)
        if elapsed > time_limit and done < total:
            if progress:
                print(f"[{label}] time limit of {time_limit:g} s: the value is estimated from {done} episodes",
                      file=sys.stderr, flush=True)
            break
        # the second call runs compiled: its time, not the first's, says what a large batch costs
        if size == FIRST_BATCH and calls >= 2 and took / FIRST_BATCH * BATCH < 5.0:
            size = min(BATCH, total)
    return np.concatenate(parts)


def _pad_states(table, tables):
    """Pad a per-state ``[X, N]`` table with zeros to the lattice tables' (padded) states."""
    return jnp.concatenate([table, jnp.zeros((tables.fixed.shape[0] - table.shape[0],) + table.shape[1:], table.dtype)])


def evaluate_exact(momdp: MOMDP, solution, tol: float = 1e-7, max_sweeps: int = 100_000) -> PolicyValue:
    """The exact value of a ``"lattice"`` solution's policy at the initial belief.

    Policy evaluation on the count lattice: ``V(x, n) = R(x, pi, n) + gamma sum_k P(k | x, b_n, pi) V(x'_k, n + e_k)``,
    with the past-cap nodes at the committed policy's value (as `lattice_policy` acts).
    The interval is the residual bound ``gamma r / (1 - gamma)``.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.planning.builders import bam_momdp
      >>> from coadapt.planning.solve import solve
      >>> m = bam_momdp(table_carrying())
      >>> sol = solve(m, progress=False)
      >>> v = evaluate_exact(m, sol)
      >>> sol.lower_bound - 1e-4 <= v.mean <= sol.upper_bound + 1e-4
      True
    """
    from coadapt.planning.lattice_vi import lattice_policy_values, lattice_tables

    if solution.method != "lattice":
        raise ValueError("evaluate_exact: needs a 'lattice' solution (use evaluate_policy for the grid)")
    m = arrays_only(momdp)
    dtype = solution.q.dtype
    arr = lattice_tables(m, solution.nodes, jnp.zeros((m.num_states, m.num_hidden)), solution.commit_values, dtype)
    actions = _pad_states(jnp.argmax(solution.q, axis=2).astype(jnp.int32), arr)  # [X, N]
    v, res = lattice_policy_values(arr, arr.fixed_lower, actions, jnp.asarray(tol, dtype), max_sweeps=max_sweeps)
    x0 = int(m.initial_state)
    val = float(v[x0, 0])
    g = float(m.discount)
    err = g * float(res) / (1 - g)
    return PolicyValue(val, (val - err, val + err), 0.0, 0)


def evaluate_on_lattice(momdp: MOMDP, policy: Policy, cap: int = 40, tol: float = 1e-7, max_sweeps: int = 100_000) -> PolicyValue:
    """The value of any belief-based policy, computed exactly on the count lattice.

    For a static-hidden MOMDP with a count lattice (`coadapt.planning.lattice`), every
    belief the policy can meet is a lattice node, so the policy is a table of actions on
    ``(x, n)`` and its value solves a linear system (iterated here). Past ``cap`` the
    policy's value is only known to lie in ``[min(0, R_min), max(0, R_max)] / (1 - gamma)``;
    evaluating with both ends gives the interval (plus the residual bound), tight when the
    cap is rarely reached. Works for the grid policy, QMDP and the belief-independent
    baselines (any `Policy` whose action depends on the belief only).

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.planning.builders import bam_momdp
      >>> from coadapt.planning.policy import qmdp_policy
      >>> m = bam_momdp(table_carrying())
      >>> v = evaluate_on_lattice(m, qmdp_policy(m))
      >>> v.ci95[1] - v.ci95[0] < 1e-3
      True
    """
    from coadapt.planning.lattice import find_lattice
    from coadapt.planning.lattice_vi import lattice_policy_values, lattice_tables
    from coadapt.planning.policy import PolicyState

    m = arrays_only(momdp)
    lat = find_lattice(m, cap, max_dims=3)
    if lat is None:
        raise ValueError("evaluate_on_lattice: the MOMDP has no count lattice (use evaluate_policy)")
    dtype = m.reward.dtype
    num_x, num_y = m.num_states, m.num_hidden
    arr = lattice_tables(m, lat, jnp.zeros((num_x, num_y)), jnp.zeros((1, num_x, num_y)), dtype)

    @jax.jit
    def table(beliefs, counts):
        def at(b, n, x):
            state = PolicyState(jnp.log(b), n, jnp.asarray(-1, jnp.int32))
            return policy.act(state, x)

        over_nodes = jax.vmap(at, in_axes=(0, 0, None))
        return jax.vmap(lambda x: over_nodes(beliefs, counts, x))(jnp.arange(num_x))

    actions = _pad_states(table(lat.beliefs.astype(dtype), lat.counts).astype(jnp.int32), arr)  # [X, N]
    beliefs = lat.beliefs.astype(dtype)
    lo = jnp.einsum("ny,xy->xn", beliefs, worst_values(m))  # no policy does worse than the worst known-y one
    hi = jnp.einsum("ny,xy->xn", beliefs, mdp_values(m).v)  # nor better than knowing y
    out = []
    for bound in (lo, hi):
        fixed_val = _pad_states(jnp.where(m.terminal[:, None], 0.0, bound), arr)
        v, res = lattice_policy_values(arr, fixed_val, actions, jnp.asarray(tol, dtype), max_sweeps=max_sweeps)
        out.append((float(v[int(m.initial_state), 0]), float(res)))
    g = float(m.discount)
    err = g * max(r for _, r in out) / (1 - g)
    (v_lo, _), (v_hi, _) = out
    return PolicyValue((v_lo + v_hi) / 2, (v_lo - err, v_hi + err), 0.0, 0)
