"""Policies over a MOMDP's beliefs: exact belief tracking and the action at a belief.

A `Policy` is a NamedTuple of pure functions (like optax's transformations), so the
evaluator, the robot and a control loop all run the same code:

* ``init() -> state`` the policy's belief state at the MOMDP's initial belief;
* ``start(state) -> state`` at the start of a new session (the belief is kept);
* ``act(state, x) -> a``;
* ``update(state, x, a, k, o) -> state`` after branch ``k`` and observation ``o``.

The belief update is exact (BAM paper Eq. 3 in general form):
``b'(y') ∝ sum_y b(y) P(k | x, a, y) T(y' | x, a, k, y) O(o | x'_k, a, y')``, in log space.

Letters: X observed states, Y hidden values, A robot actions, K branches, O observations,
D lattice count axes, J committed policies.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning import grid as grid_mod
from coadapt.planning.lattice import node_index
from coadapt.planning.mdp import arrays_only
from coadapt.planning.momdp import MOMDP


class PolicyState(NamedTuple):
    """What a policy remembers.

    Attributes:
      log_belief: ``[Y]`` normalised log belief over the hidden value.
      counts: int32 ``[D]`` lattice counts (``D = 0`` off the lattice).
      commit: int32 ``[]`` the committed known-y policy past the lattice cap (-1: none).
    """

    log_belief: jax.Array
    counts: jax.Array
    commit: jax.Array


class Policy(NamedTuple):
    """A MOMDP policy as pure functions (see the module docstring)."""

    init: Callable[[], PolicyState]
    start: Callable[[PolicyState], PolicyState]
    act: Callable[[PolicyState, jax.Array], jax.Array]
    update: Callable[..., PolicyState]


def belief_update(m: MOMDP, log_belief, x, a, k, o=0):
    """Exact belief after branch ``k`` and observation ``o`` of action ``a`` in ``x``.

    ``log b'(y') = logsumexp_y [log b(y) + log P(k | x, a, y) + log T(y' | ...)] + log O(o | x'_k, a, y')``,
    normalised. For BAM this is `coadapt.models.bam.belief_update` (a test checks it).

    Args:
      m: the MOMDP.
      log_belief: ``[Y]`` normalised log belief.
      x, a, k, o: ints.

    Returns:
      ``[Y]`` the normalised log belief (``-inf`` everywhere if the step was impossible).

    Example:
      >>> import jax.numpy as jnp
      >>> from coadapt.planning.builders import tiger_momdp
      >>> m = tiger_momdp()
      >>> b = belief_update(m, jnp.log(jnp.array([0.5, 0.5])), 0, 0, 0, 0)   # listen, hear left
      >>> [round(float(v), 2) for v in jnp.exp(b)]
      [0.85, 0.15]
    """
    log_lik = jnp.log(m.branch_prob[x, a, k])  # [Y]
    joint = log_belief + log_lik
    if m.hidden_transition is not None:
        joint = jax.scipy.special.logsumexp(joint[:, None] + jnp.log(m.hidden_transition[x, a, k]), axis=0)
    x_next = m.successor[x, a, k]
    joint = joint + jnp.log(m.observation[x_next, a, :, o])
    top = jnp.max(joint)
    return joint - jnp.where(jnp.isfinite(top), jax.scipy.special.logsumexp(joint), 0.0)


def _no_counts(log_prior):
    return PolicyState(jnp.asarray(log_prior), jnp.zeros((0,), jnp.int32), jnp.asarray(-1, jnp.int32))


def _log(v):
    return jnp.log(jnp.asarray(v))


def lattice_policy(solution, momdp: MOMDP) -> Policy:
    """The policy of a ``"lattice"`` `Solution`: greedy in the certified lower table.

    At counts ``n`` within the cap it takes ``argmax_a q[x, n, a]``; on first reaching a
    count past the cap it commits to the known-y policy ``sigma_j`` with the best
    ``b_n . V_j(x)`` (the value the solver's lower bound assumed) for the rest of the session.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.planning.builders import bam_momdp
      >>> from coadapt.planning.solve import solve
      >>> m = bam_momdp(table_carrying())
      >>> pol = lattice_policy(solve(m, progress=False), m)
      >>> int(pol.act(pol.init(), 0))   # cw: the robot first insists on Goal 1
      0
    """
    m = arrays_only(momdp)
    lat = solution.nodes
    q = solution.q  # [X, N, A]
    sigma = solution.commit_policies  # [J, X]
    sigma_v = solution.commit_values  # [J, X, Y]
    side = lat.side
    classes = lat.classes

    def commit_choice(state, x):
        past = jnp.any(state.counts > side - 2)
        b = jnp.exp(state.log_belief)
        best = jnp.argmax(sigma_v[:, x] @ b).astype(jnp.int32)
        return jnp.where(state.commit >= 0, state.commit, jnp.where(past, best, -1))

    def init():
        return PolicyState(_log(m.initial_belief), jnp.zeros((lat.num_dims,), jnp.int32), jnp.asarray(-1, jnp.int32))

    def start(state):
        return state._replace(commit=commit_choice(state._replace(commit=jnp.asarray(-1, jnp.int32)), m.initial_state))

    def act(state, x):
        greedy = jnp.argmax(q[x, node_index(lat, state.counts)])
        return jnp.where(state.commit >= 0, sigma[jnp.maximum(state.commit, 0), x], greedy).astype(jnp.int32)

    def update(state, x, a, k, o=0):
        c = classes[x, a, k, o]
        counts = state.counts + (jnp.arange(lat.num_dims) == c - 1).astype(jnp.int32)
        new = PolicyState(belief_update(m, state.log_belief, x, a, k, o), counts, state.commit)
        return new._replace(commit=commit_choice(new, m.successor[x, a, k]))

    return Policy(init, start, act, update)


def lookahead_q(m: MOMDP, values, resolution: int, log_belief, x):
    """``[A]`` one-step lookahead at an exact belief on interpolated grid values ``[X, G]``.

    ``Q(a) = b . R(x, a) + gamma sum_{k, o} P(k, o | x, b, a) U(x'_k, b'_{a k o})``.
    """
    b = jnp.exp(log_belief)
    num_a, num_k, num_o = m.num_actions, m.num_branches, m.num_observations

    def one(a, k, o):
        nb = belief_update(m, log_belief, x, a, k, o)
        p = _joint_prob(m, b, x, a, k, o)
        idx, w = grid_mod.interpolate(jnp.exp(nb), resolution)
        return p * (w * values[m.successor[x, a, k], idx]).sum()

    a, k, o = jnp.meshgrid(jnp.arange(num_a), jnp.arange(num_k), jnp.arange(num_o), indexing="ij")
    nxt = jax.vmap(one)(a.ravel(), k.ravel(), o.ravel()).reshape(num_a, num_k * num_o).sum(1)
    return m.reward[x] @ b + m.discount * nxt


def _joint_prob(m: MOMDP, b, x, a, k, o):
    """``P(k, o | x, b, a)``."""
    pk = b * m.branch_prob[x, a, k]  # [Y]
    if m.hidden_transition is not None:
        pk = pk @ m.hidden_transition[x, a, k]
    return pk @ m.observation[m.successor[x, a, k], a, :, o]


def grid_policy(solution, momdp: MOMDP) -> Policy:
    """The policy of a ``"grid"`` `Solution`: one-step lookahead on the interpolated upper values."""
    m = arrays_only(momdp)
    values = solution.upper
    resolution = solution.nodes.resolution

    def act(state, x):
        return jnp.argmax(lookahead_q(m, values, resolution, state.log_belief, x)).astype(jnp.int32)

    def update(state, x, a, k, o=0):
        return state._replace(log_belief=belief_update(m, state.log_belief, x, a, k, o))

    return Policy(lambda: _no_counts(_log(m.initial_belief)), lambda s: s, act, update)


def qmdp_policy(momdp: MOMDP, q_mdp=None) -> Policy:
    """The QMDP baseline: ``argmax_a sum_y b(y) Q_mdp(x, a, y)`` with exact belief tracking.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> pol = qmdp_policy(tiger_momdp())
      >>> int(pol.act(pol.init(), 0))   # at the uniform belief QMDP listens
      0
    """
    from coadapt.planning.mdp import mdp_values

    m = arrays_only(momdp)
    q = mdp_values(m).q if q_mdp is None else q_mdp  # [X, A, Y]

    def act(state, x):
        return jnp.argmax(q[x] @ jnp.exp(state.log_belief)).astype(jnp.int32)

    def update(state, x, a, k, o=0):
        return state._replace(log_belief=belief_update(m, state.log_belief, x, a, k, o))

    return Policy(lambda: _no_counts(_log(m.initial_belief)), lambda s: s, act, update)


def fixed_policy(momdp: MOMDP, actions) -> Policy:
    """A belief-independent policy: ``actions[x]`` (e.g. the Fixed robot's, per observed state)."""
    m = arrays_only(momdp)
    actions = jnp.asarray(actions, jnp.int32)

    def update(state, x, a, k, o=0):
        return state._replace(log_belief=belief_update(m, state.log_belief, x, a, k, o))

    return Policy(lambda: _no_counts(_log(m.initial_belief)), lambda s: s, lambda s, x: actions[x], update)


def solution_policy(solution, momdp: MOMDP) -> Policy:
    """The policy of any `Solution` (`lattice_policy` or `grid_policy`)."""
    return lattice_policy(solution, momdp) if solution.method == "lattice" else grid_policy(solution, momdp)


def make_step(policy: Policy, momdp: MOMDP):
    """A jitted control-loop step ``(state, x, a, k, o) -> (state', x', a')``.

    Update the belief with what was seen after action ``a`` in ``x`` (branch ``k``, for BAM
    the human's action; observation ``o``), move to ``x' = successor[x, a, k]``, and pick
    the next action there.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> step = make_step(qmdp_policy(tiger_momdp()), tiger_momdp())
      >>> pol = qmdp_policy(tiger_momdp())
      >>> state, x, a = step(pol.init(), 0, 0, 0, 0)
      >>> int(x), int(a)
      (0, 0)
    """
    succ = jnp.asarray(momdp.successor)

    @jax.jit
    def _step(state, x, a, k, o):
        state = policy.update(state, x, a, k, o)
        x_next = succ[x, a, k]
        return state, x_next, policy.act(state, x_next)

    def i32(v):  # a host int32 whatever comes in: one compiled version, no device_put per argument
        return np.int32(v)

    def step(state, x, a, k, o=0):
        return _step(state, i32(x), i32(a), i32(k), i32(o))

    step.jitted = _step
    return step


def replay_beliefs(policy: Policy, momdp: MOMDP, actions, branches, observations=None):
    """``[T + 1, Y]`` the policy's belief along a logged episode (before each step, then after the last).

    Args:
      policy: a `Policy`.
      momdp: its MOMDP (the episode starts at ``initial_state``).
      actions: int ``[T]`` the robot's actions; branches: int ``[T]`` (for BAM the human's actions).
      observations: int ``[T]`` (default zeros).

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> m = tiger_momdp()
      >>> b = replay_beliefs(qmdp_policy(m), m, [0, 0], [0, 0], [1, 1])
      >>> [round(float(v), 3) for v in b[-1]]
      [0.03, 0.97]
    """
    actions = jnp.asarray(actions, jnp.int32)
    branches = jnp.asarray(branches, jnp.int32)
    observations = jnp.zeros_like(actions) if observations is None else jnp.asarray(observations, jnp.int32)
    succ = jnp.asarray(momdp.successor)

    def step(carry, inputs):
        state, x = carry
        a, k, o = inputs
        new = policy.update(state, x, a, k, o)
        return (new, succ[x, a, k]), jnp.exp(new.log_belief)

    state0 = policy.start(policy.init())
    _, beliefs = jax.lax.scan(step, (state0, jnp.asarray(momdp.initial_state, jnp.int32)), (actions, branches, observations))
    return jnp.concatenate([jnp.exp(state0.log_belief)[None], beliefs])
