"""Policies over a MOMDP's beliefs: exact belief tracking and the action at a belief.

A `Policy` is a NamedTuple of pure functions (like optax's transformations), so the
evaluator, the robot and a control loop all run the same code:

* ``init() -> state`` the policy's belief state at the MOMDP's initial belief;
* ``start(state) -> state`` at the start of a new session (the belief is kept);
* ``act(state, x) -> a``;
* ``update(state, x, a, k, o) -> state`` after branch ``k`` and observation ``o``.

The built-in policies are pytrees: module-level functions wrapped in
`jax.tree_util.Partial` with the MOMDP's and the solution's arrays as leaves (static
sizes come from the arrays' shapes, or sit in the function). So a policy can be passed
to a jitted function, and a freshly built one of the same shapes does not recompile it.

The belief update is exact (BAM paper Eq. 3 in general form):
``b'(y') ∝ sum_y b(y) P(k | x, a, y) T(y' | x, a, k, y) O(o | x'_k, a, y')``, in log space.
A step of probability zero under every hidden value leaves the log belief ``-inf``
everywhere, for good (`is_impossible`); `make_step` and `replay_beliefs` raise
`coadapt.errors.ImpossibleObservation` there.

Letters: X observed states, Y hidden values, A robot actions, K branches, O observations,
D lattice count axes, J committed policies.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from coadapt.errors import ImpossibleObservation
from coadapt.planning import grid as grid_mod
from coadapt.planning.lattice import Lattice, node_index
from coadapt.planning.mdp import arrays_only
from coadapt.planning.momdp import MOMDP


class PolicyState(NamedTuple):
    """What a policy remembers.

    Attributes:
      log_belief: ``[Y]`` normalised log belief over the hidden value; ``-inf`` everywhere
        once a step had probability zero under every value (see `is_impossible`).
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


def is_impossible(state: PolicyState) -> jax.Array:
    """bool ``[]``: the belief became impossible (a step of probability zero under every value).

    Example:
      >>> import jax.numpy as jnp
      >>> from coadapt.planning.builders import tiger_momdp
      >>> m = tiger_momdp()
      >>> pol = qmdp_policy(m)
      >>> bool(is_impossible(pol.init())), bool(is_impossible(pol.init()._replace(log_belief=jnp.full(2, -jnp.inf))))
      (False, True)
    """
    return ~jnp.isfinite(jnp.max(state.log_belief))


def _arrays(tree):
    """Every leaf a JAX array (a model read from a file holds NumPy arrays and floats)."""
    return jax.tree_util.tree_map(jnp.asarray, tree)


def _momdp(momdp: MOMDP) -> MOMDP:
    return _arrays(arrays_only(momdp))


def _prior_state(m: MOMDP, num_dims: int = 0) -> PolicyState:
    return PolicyState(jnp.log(m.initial_belief), jnp.zeros((num_dims,), jnp.int32), jnp.asarray(-1, jnp.int32))


def _same(state):
    return state


def _track(m: MOMDP, state, x, a, k, o=0):
    """The update of the policies off the lattice: the exact belief, nothing else."""
    return state._replace(log_belief=belief_update(m, state.log_belief, x, a, k, o))


# --- the lattice policy ---------------------------------------------------------------------


class _LatticeTables(NamedTuple):
    m: MOMDP
    lattice: Lattice
    q: jax.Array  # [X, N, A]
    sigma: jax.Array  # [J, X] the known-y policies committed to past the cap
    sigma_v: jax.Array  # [J, X, Y] their values


def _commit_choice(t: _LatticeTables, state, x):
    past = jnp.any(state.counts > t.lattice.side - 2)
    best = jnp.argmax(t.sigma_v[:, x] @ jnp.exp(state.log_belief)).astype(jnp.int32)
    return jnp.where(state.commit >= 0, state.commit, jnp.where(past, best, -1))


def _lattice_init(t: _LatticeTables):
    return _prior_state(t.m, t.lattice.num_dims)


def _lattice_start(t: _LatticeTables, state):
    fresh = state._replace(commit=jnp.asarray(-1, jnp.int32))
    return state._replace(commit=_commit_choice(t, fresh, t.m.initial_state))


def _lattice_act(t: _LatticeTables, state, x):
    greedy = jnp.argmax(t.q[x, node_index(t.lattice, state.counts)])
    return jnp.where(state.commit >= 0, t.sigma[jnp.maximum(state.commit, 0), x], greedy).astype(jnp.int32)


def _lattice_update(t: _LatticeTables, state, x, a, k, o=0):
    lat = t.lattice
    c = lat.classes[x, a, k, o]
    counts = state.counts + (jnp.arange(lat.num_dims) == c - 1).astype(jnp.int32)
    new = PolicyState(belief_update(t.m, state.log_belief, x, a, k, o), counts, state.commit)
    return new._replace(commit=_commit_choice(t, new, t.m.successor[x, a, k]))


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
    t = _LatticeTables(_momdp(momdp), *_arrays((solution.nodes, solution.q, solution.commit_policies, solution.commit_values)))
    return Policy(Partial(_lattice_init, t), Partial(_lattice_start, t), Partial(_lattice_act, t), Partial(_lattice_update, t))


# --- the grid policy, QMDP and fixed actions ----------------------------------------------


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
        # a branch of probability zero (an invalid human action) has no defined next belief
        return jnp.where(p > 0, p * (w * values[m.successor[x, a, k], idx]).sum(), 0.0)

    a, k, o = jnp.meshgrid(jnp.arange(num_a), jnp.arange(num_k), jnp.arange(num_o), indexing="ij")
    nxt = jax.vmap(one)(a.ravel(), k.ravel(), o.ravel()).reshape(num_a, num_k * num_o).sum(1)
    return m.reward[x] @ b + m.discount * nxt


def _joint_prob(m: MOMDP, b, x, a, k, o):
    """``P(k, o | x, b, a)``."""
    pk = b * m.branch_prob[x, a, k]  # [Y]
    if m.hidden_transition is not None:
        pk = pk @ m.hidden_transition[x, a, k]
    return pk @ m.observation[m.successor[x, a, k], a, :, o]


@dataclasses.dataclass(frozen=True)
class _GridAct:
    """The grid policy's act; the resolution (static) is part of the function, so of the treedef."""

    resolution: int

    def __call__(self, m, values, state, x):
        return jnp.argmax(lookahead_q(m, values, self.resolution, state.log_belief, x)).astype(jnp.int32)


def _belief_policy(m: MOMDP, act) -> Policy:
    """A policy that tracks the exact belief only (no lattice counts), acting by ``act``."""
    return Policy(Partial(_prior_state, m), Partial(_same), act, Partial(_track, m))


def grid_policy(solution, momdp: MOMDP) -> Policy:
    """The policy of a ``"grid"`` `Solution`: one-step lookahead on the interpolated upper values.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> from coadapt.planning.solve import solve
      >>> m = tiger_momdp()
      >>> pol = grid_policy(solve(m, resolution=10, progress=False), m)
      >>> int(pol.act(pol.init(), 0))   # at the uniform belief it listens
      0
    """
    m = _momdp(momdp)
    return _belief_policy(m, Partial(_GridAct(solution.nodes.resolution), m, jnp.asarray(solution.upper)))


def _qmdp_act(q, state, x):
    return jnp.argmax(q[x] @ jnp.exp(state.log_belief)).astype(jnp.int32)


def qmdp_policy(momdp: MOMDP, q_mdp=None) -> Policy:
    """The QMDP baseline: ``argmax_a sum_y b(y) Q_mdp(x, a, y)`` with exact belief tracking.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> pol = qmdp_policy(tiger_momdp())
      >>> int(pol.act(pol.init(), 0))   # at the uniform belief QMDP listens
      0
    """
    from coadapt.planning.mdp import mdp_values

    m = _momdp(momdp)
    q = mdp_values(m).q if q_mdp is None else jnp.asarray(q_mdp)  # [X, A, Y]
    return _belief_policy(m, Partial(_qmdp_act, q))


def _table_act(actions, state, x):
    return actions[x]


def fixed_policy(momdp: MOMDP, actions) -> Policy:
    """A belief-independent policy: ``actions[x]`` (e.g. the Fixed robot's, per observed state).

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> pol = fixed_policy(tiger_momdp(), [1])   # always open the left door
      >>> int(pol.act(pol.init(), 0))
      1
    """
    return _belief_policy(_momdp(momdp), Partial(_table_act, jnp.asarray(actions, jnp.int32)))


def solution_policy(solution, momdp: MOMDP) -> Policy:
    """The policy of any `Solution` (`lattice_policy` or `grid_policy`)."""
    return lattice_policy(solution, momdp) if solution.method == "lattice" else grid_policy(solution, momdp)


# --- control loops and logged episodes ----------------------------------------------------


def _impossible_message(t: int, x, a, k, o) -> str:
    return (f"step {t}: branch {int(k)} and observation {int(o)} after action {int(a)} in observed state {int(x)} "
            f"have probability zero under every hidden value (a model with eps = 0?)")


class _Step:
    """The control-loop step `make_step` returns; ``steps`` counts its calls (the step index)."""

    def __init__(self, jitted):
        self.jitted = jitted
        self.steps = 0

    def __call__(self, state, x, a, k, o=0):
        # host int32 whatever comes in: one compiled version, no device_put per argument
        args = tuple(np.int32(v) for v in (x, a, k, o))
        state, x_next, a_next, bad = self.jitted(state, *args)
        t, self.steps = self.steps, self.steps + 1
        if bad:
            raise ImpossibleObservation(_impossible_message(t, *args))
        return state, x_next, a_next


def make_step(policy: Policy, momdp: MOMDP):
    """A jitted control-loop step ``(state, x, a, k, o) -> (state', x', a')``.

    Update the belief with what was seen after action ``a`` in ``x`` (branch ``k``, for BAM
    the human's action; observation ``o``), move to ``x' = successor[x, a, k]``, and pick
    the next action there. Steps are numbered by the calls of the returned function, from 0
    (its ``steps`` attribute; make one per episode, or reset it).

    Raises:
      ImpossibleObservation: (from the step) the step has probability zero under every
        hidden value; the message names the step.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> step = make_step(qmdp_policy(tiger_momdp()), tiger_momdp())
      >>> pol = qmdp_policy(tiger_momdp())
      >>> state, x, a = step(pol.init(), 0, 0, 0, 0)
      >>> int(x), int(a), step.steps
      (0, 0, 1)
    """
    succ = jnp.asarray(momdp.successor)

    @jax.jit
    def _step(state, x, a, k, o):
        state = policy.update(state, x, a, k, o)
        x_next = succ[x, a, k]
        return state, x_next, policy.act(state, x_next), is_impossible(state)

    return _Step(_step)


def replay_beliefs(policy: Policy, momdp: MOMDP, actions, branches, observations=None):
    """``[T + 1, Y]`` the policy's belief along a logged episode (before each step, then after the last).

    Args:
      policy: a `Policy`.
      momdp: its MOMDP (the episode starts at ``initial_state``).
      actions: int ``[T]`` the robot's actions; branches: int ``[T]`` (for BAM the human's actions).
      observations: int ``[T]`` (default zeros).

    Raises:
      ImpossibleObservation: a logged step has probability zero under every hidden value;
        the message names its index ``t`` (0-based).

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
        return (new, succ[x, a, k]), (new.log_belief, x)

    state0 = policy.start(policy.init())
    x0 = jnp.asarray(momdp.initial_state, jnp.int32)
    _, (log_beliefs, states) = jax.lax.scan(step, (state0, x0), (actions, branches, observations))
    bad = np.flatnonzero(~np.isfinite(np.asarray(log_beliefs).max(axis=1)))
    if len(bad):
        t = int(bad[0])
        raise ImpossibleObservation(_impossible_message(t, states[t], actions[t], branches[t], observations[t]))
    return jnp.concatenate([jnp.exp(state0.log_belief)[None], jnp.exp(log_beliefs)])
