"""Rewards from demonstrations by inverse reinforcement learning, on a finite MDP given as arrays.

The MDP (`FiniteMDP`) is a table: ``transition[s, a, s'] = P(s' | s, a)``, features
``phi(s, a)`` and a linear reward ``R(s, a) = phi(s, a) . w``. Terminal states absorb with
zero reward: their value is 0, nothing leaves them and their features never count.
Only ``valid`` actions may be taken.

* `value_iteration`: ``V(s) = max_a Q(s, a)``, ``Q(s, a) = R(s, a) + gamma sum_s' P(s' | s, a) V(s')``
  (the optimal, deterministic policies; `optimal_actions` gives every action within a tolerance).
* `soft_value_iteration`: ``V(s) = log sum_a exp Q(s, a)`` over valid actions, the same ``Q``:
  the maximum-causal-entropy policy ``pi(a | s) = exp(Q(s, a) - V(s))`` (Ziebart 2010), infinite
  horizon, discounted.
* `visitation`: the discounted occupancy of a policy, exactly, by one linear solve:
  ``d = rho_0 + gamma P_pi^T d`` (``P_pi`` with the rows of terminal states zero),
  ``d(s, a) = d(s) pi(a | s)`` and the feature expectations ``mu = sum_sa d(s, a) phi(s, a)``
  (thesis Eq. 5.4 with state-action features).
* `empirical_feature_expectations`: ``mu_hat = 1/N sum_i sum_t gamma^t phi(s_t^i, a_t^i)`` (thesis Eq. 5.5).
* `maxent_irl`: maximum-causal-entropy IRL in its discounted, infinite-horizon form. It maximises
  the concave dual

      g(w) = w . mu_hat - sum_s rho_0(s) V_w(s) - l2 / 2 |w|^2,      grad g = mu_hat - mu_soft(w) - l2 w,

  where ``V_w`` is the soft value. The gradient is the feature-matching gradient exactly: the
  soft value at the fixed point is differentiated implicitly (a custom VJP whose adjoint is the
  visitation solve), so ``jax.grad`` of ``g`` through the jitted soft value iteration *is*
  ``mu_hat - mu_soft(w)``. We optimise ``g`` rather than the log-likelihood of the demonstrated
  actions because its gradient is the feature gap for any dynamics; with deterministic
  transitions and demonstrations that end in terminal states the two coincide
  (`demo_log_likelihood` ``= g`` with ``l2 = 0``, ``rho_0`` the demonstrations' first states),
  with stochastic ones they differ by a zero-mean term. Optimised with optax (L-BFGS or Adam),
  stopped when ``|grad g|_inf <= gtol``; a `coadapt.errors.ConvergenceWarning` otherwise.
* `projection_irl`: Abbeel and Ng's apprenticeship learning as the thesis (Sec. 5.5.3) describes
  it: a random policy ``pi^(0)``; each iteration the point ``mu_bar`` of the convex hull of the
  policies' feature expectations nearest ``mu_hat`` (the QP of Eq. 5.6, solved exactly by
  Wolfe's minimum-norm-point algorithm, or Abbeel and Ng's projection onto one segment),
  ``t = |mu_hat - mu_bar|``, ``w = (mu_hat - mu_bar) / t``; stop when ``t <= eps``; else the
  optimal policy of ``w`` joins the set. The reward is the average of ``w`` over the second half
  of the iterations. Feature expectations are exact (`visitation`), never Monte Carlo. The
  thesis leaves ``eps`` open; the default is twice the standard error of ``mu_hat``
  (`feature_expectation_stderr`): nearer than that the demonstrations cannot tell policies
  apart. The averaged ``w`` is a heuristic (Abbeel and Ng guarantee only the *mixture* of
  policies): when the demonstrator is stochastic its ``mu_hat`` lies inside the set of
  achievable feature expectations, late ``w^(i)`` are nearly arbitrary directions, and the
  result depends on ``eps`` and on ``pi^(0)``; ``output="nearest"`` returns instead the
  ``w^(i)`` whose optimal policy came nearest ``mu_hat``.

Arrays keep the dtype they are given (float32 by default in JAX; float64 under x64).

Letters: S states, A actions, F features, N demonstrations, T steps, M projection iterations.
"""

from __future__ import annotations

import warnings
import weakref
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from coadapt.errors import ConvergenceWarning, InputError

_HI = jax.lax.Precision.HIGHEST
OPTIMIZERS = ("lbfgs", "adam")
"""`maxent_irl` optimisers: optax's L-BFGS (a backtracking line search that accepts changes within
rounding of the objective) or Adam."""
OUTPUTS = ("second-half", "nearest")
"""`projection_irl` rewards: ``second-half``, the mean of ``w^(i)`` over the second half of the
iterations (the thesis); ``nearest``, the ``w^(i)`` whose optimal policy's feature expectations
lie nearest the demonstrations' (not in the thesis)."""
HULLS = ("exact", "segment")
"""`projection_irl` hull steps: ``exact``, the nearest point of the whole convex hull (thesis
Eq. 5.6); ``segment``, Abbeel and Ng's projection onto the segment from the last point."""


class FiniteMDP(NamedTuple):
    """A finite MDP with a linear reward ``R(s, a) = features[s, a] @ w``.

    Attributes:
      transition: float ``[S, A, S]`` ``P(s' | s, a)``; rows of valid actions in non-terminal
        states sum to 1, the others are ignored.
      features: float ``[S, A, F]`` ``phi(s, a)``; ignored in terminal states.
      discount: float ``[]`` gamma in ``[0, 1)``.
      initial: float ``[S]`` the start distribution.
      terminal: bool ``[S]`` absorbing states with zero reward.
      valid: bool ``[S, A]`` the actions that may be taken (at least one per non-terminal state).
    """

    transition: jax.Array
    features: jax.Array
    discount: jax.Array
    initial: jax.Array
    terminal: jax.Array
    valid: jax.Array

    @property
    def num_states(self) -> int:
        return int(self.transition.shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.transition.shape[1])

    @property
    def num_features(self) -> int:
        return int(self.features.shape[2])


class Values(NamedTuple):
    """The result of `value_iteration` or `soft_value_iteration`.

    Attributes:
      q: ``[S, A]`` ``Q(s, a)``; ``-inf`` on invalid actions, 0 on the valid ones of terminal states.
      v: ``[S]`` ``V(s)`` (0 in terminal states).
      policy: ``[S, A]`` action probabilities: greedy (first best action) or soft ``exp(q - v)``;
        uniform over the valid actions of terminal states.
      iterations: int ``[]`` sweeps run.
      residual: ``[]`` the last sup-norm change of ``v``.
      converged: bool ``[]`` ``residual <= tol * max(1, |v|_inf)``.
    """

    q: jax.Array
    v: jax.Array
    policy: jax.Array
    iterations: jax.Array
    residual: jax.Array
    converged: jax.Array


class Visitation(NamedTuple):
    """Discounted occupancies of a policy (`visitation`).

    Attributes:
      state: ``[S]`` ``d(s) = sum_t gamma^t P(s_t = s)``, terminal states included.
      state_action: ``[S, A]`` ``d(s) pi(a | s)``; 0 in terminal states.
      features: ``[F]`` ``mu = sum_sa d(s, a) phi(s, a)``.
    """

    state: jax.Array
    state_action: jax.Array
    features: jax.Array


class Trajectories(NamedTuple):
    """Demonstrated state-action sequences, padded.

    Attributes:
      state: int ``[N, T]`` state indices.
      action: int ``[N, T]`` action indices (valid where ``mask``).
      mask: bool ``[N, T]`` True on real steps: a prefix of each row.
    """

    state: np.ndarray
    action: np.ndarray
    mask: np.ndarray


class MaxEntResult(NamedTuple):
    """The result of `maxent_irl`.

    Attributes:
      weights: ``[F]`` the reward weights ``w``.
      objective: ``[]`` the dual ``g(w)`` (with its L2 term).
      grad_norm: ``[]`` ``|grad g(w)|_inf`` (the stopping criterion).
      feature_gap: ``[]`` ``|mu_hat - mu_soft(w)|_inf`` (equals ``grad_norm`` when ``l2 = 0``).
      mu_demo: ``[F]`` the demonstrations' feature expectations ``mu_hat``.
      mu_model: ``[F]`` ``mu_soft(w)``.
      iterations: int ``[]`` optimiser steps.
      converged: bool ``[]`` ``grad_norm <= gtol``.
    """

    weights: jax.Array
    objective: jax.Array
    grad_norm: jax.Array
    feature_gap: jax.Array
    mu_demo: jax.Array
    mu_model: jax.Array
    iterations: jax.Array
    converged: jax.Array


class ProjectionResult(NamedTuple):
    """The result of `projection_irl` (float64 NumPy; ``M`` policies after the random one).

    Attributes:
      weights: ``[F]`` the reward: the mean of ``w^(i)`` over the second half of the iterations
        (``i > M // 2``; ``output="second-half"``), or the ``w^(i)`` whose ``mu^(i)`` lies nearest
        ``mu_hat`` (``output="nearest"``); ``w^(1)`` when the random policy already met ``eps``.
      weight_history: ``[M', F]`` every ``w^(i)`` (unit vectors; ``M' = M`` or ``M + 1``
        when the last one stopped the loop).
      distance: ``[M']`` ``t^(i) = |mu_hat - mu_bar^(i)|``.
      mu_policies: ``[M + 1, F]`` ``mu(pi^(0)), ..., mu(pi^(M))``.
      policies: int ``[M + 1, S]`` the deterministic policies (``pi^(0)`` the random one).
      mixture: ``[M + 1]`` ``lambda``: the mixture of the policies nearest ``mu_hat``.
      mu_demo: ``[F]`` ``mu_hat``.
      iterations: ``M``.
      converged: ``t <= eps`` at the end.
      stationary: the last optimal policy did not move ``mu_bar`` (``w . (mu^(M) - mu_bar) <= 0``
        up to rounding): ``mu_bar`` is then the nearest point of *every* policy's feature
        expectations, and the remaining distance a mismatch between demonstrations and MDP.
    """

    weights: np.ndarray
    weight_history: np.ndarray
    distance: np.ndarray
    mu_policies: np.ndarray
    policies: np.ndarray
    mixture: np.ndarray
    mu_demo: np.ndarray
    iterations: int
    converged: bool
    stationary: bool


class MatchReport(NamedTuple):
    """How often demonstrated actions are optimal (`match_rate`).

    Attributes:
      rate: share of counted steps whose demonstrated action is among the optimal actions.
      distinct_rate: the same over distinct counted ``(state, action)`` pairs.
      unique_rate: share of counted steps whose optimal action set is a single action.
      steps: counted steps (masked, in states with at least two valid actions).
    """

    rate: float
    distinct_rate: float
    unique_rate: float
    steps: int


# ------------------------------------------------------------------ input checks


def _concrete(*trees) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(trees))


_CHECKED: dict = {}  # (leaf ids, atol) -> weak references to the leaves of an MDP that passed check_mdp


def _already_checked(mdp: FiniteMDP, atol: float) -> bool:
    refs = _CHECKED.get((tuple(map(id, mdp)), atol))
    return refs is not None and all(r() is v for r, v in zip(refs, mdp))


def _remember(mdp: FiniteMDP, atol: float) -> None:
    if len(_CHECKED) > 64:  # forget the MDPs that no longer exist
        for k in [k for k, refs in _CHECKED.items() if any(r() is None for r in refs)]:
            del _CHECKED[k]
    _CHECKED[(tuple(map(id, mdp)), atol)] = tuple(weakref.ref(v) for v in mdp)


def check_mdp(mdp: FiniteMDP, *, atol: float = 1e-4) -> FiniteMDP:
    """Check a `FiniteMDP` and return it as JAX arrays (float arrays keep their dtype).

    Raises `coadapt.errors.InputError` naming the field and the first bad index: shapes,
    non-finite values, negative probabilities, valid rows of ``transition`` or ``initial``
    that do not sum to 1 (within ``atol``), a discount outside ``[0, 1)``, a live state
    without a valid action. The returned MDP's (immutable) arrays are remembered, so passing
    it again skips the checks.

    Example:
      >>> m = FiniteMDP(np.ones((1, 1, 1)), np.zeros((1, 1, 2)), 0.9, np.ones(1), np.zeros(1, bool), np.ones((1, 1), bool))
      >>> check_mdp(m).features.shape
      (1, 1, 2)
      >>> check_mdp(m._replace(discount=1.0))
      Traceback (most recent call last):
      ...
      coadapt.errors.InputError: FiniteMDP.discount: 1.0 must lie in [0, 1)
    """
    if not isinstance(mdp, FiniteMDP):
        raise InputError(f"expected a FiniteMDP, got {type(mdp).__name__}")
    if not _concrete(mdp) or _already_checked(mdp, atol):
        return mdp
    p, phi, rho = (np.asarray(a) for a in (mdp.transition, mdp.features, mdp.initial))
    term, valid = np.asarray(mdp.terminal), np.asarray(mdp.valid)
    if p.ndim != 3 or p.shape[0] != p.shape[2]:
        raise InputError(f"FiniteMDP.transition: expected shape [S, A, S], got {p.shape}")
    s, a = p.shape[:2]
    for name, arr, shape in (("features", phi, (s, a)), ("initial", rho, (s,)), ("terminal", term, (s,)),
                             ("valid", valid, (s, a))):
        if arr.shape[:len(shape)] != shape or arr.ndim != len(shape) + (name == "features"):
            want = "[S, A, F]" if name == "features" else "[" + ", ".join("SA"[i] for i in range(len(shape))) + "]"
            raise InputError(f"FiniteMDP.{name}: expected shape {want} = {shape + (('F',) if name == 'features' else ())}, "
                             f"got {arr.shape}")
    for name, arr in (("transition", p), ("features", phi), ("initial", rho)):
        if not np.issubdtype(arr.dtype, np.floating):
            raise InputError(f"FiniteMDP.{name}: expected a float array, got dtype {arr.dtype}")
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            raise InputError(f"FiniteMDP.{name}{list(bad[0])}: {arr[tuple(bad[0])]} is not finite")
    for name, arr in (("terminal", term), ("valid", valid)):
        if arr.dtype != bool:
            raise InputError(f"FiniteMDP.{name}: expected a bool array, got dtype {arr.dtype}")
    gamma = np.asarray(mdp.discount)
    if gamma.shape != () or not 0.0 <= float(gamma) < 1.0:
        raise InputError(f"FiniteMDP.discount: {gamma.tolist()} must lie in [0, 1)")
    live = valid & ~term[:, None]
    bad = np.argwhere((p < 0) & live[:, :, None])
    if bad.size:
        raise InputError(f"FiniteMDP.transition{list(bad[0])}: negative probability {p[tuple(bad[0])]}")
    sums = p.sum(axis=2)
    bad = np.argwhere(live & (np.abs(sums - 1.0) > atol))
    if bad.size:
        i, j = bad[0]
        raise InputError(f"FiniteMDP.transition[{i}, {j}]: sums to {sums[i, j]:.6g} (a valid action's row must sum to 1)")
    stuck = np.flatnonzero(~term & ~valid.any(axis=1))
    if stuck.size:
        raise InputError(f"FiniteMDP.valid[{stuck[0]}]: a non-terminal state without a valid action")
    if (rho < 0).any() or abs(rho.sum() - 1.0) > atol:
        raise InputError(f"FiniteMDP.initial: must be a distribution (non-negative, sum 1), sums to {rho.sum():.6g}")
    out = FiniteMDP(*(v if isinstance(v, jax.Array) else jnp.asarray(v) for v in mdp))
    _remember(out, atol)
    return out


def _check_weights(mdp: FiniteMDP, weights, where: str):
    if not _concrete(weights):
        return weights
    w = np.asarray(weights)
    if w.shape != (mdp.num_features,):
        raise InputError(f"{where}: weights must have shape [F] = ({mdp.num_features},), got {w.shape}")
    if not np.isfinite(w).all():
        raise InputError(f"{where}: weights must be finite, got {w.tolist()}")
    return w


def check_trajectories(mdp: FiniteMDP, demos: Trajectories, *, prefix: bool = True) -> Trajectories:
    """Check demonstrations against an MDP; return them as NumPy arrays.

    Raises `coadapt.errors.InputError` for mismatched shapes, a mask that is not a prefix of
    its row (unless ``prefix=False``), indices out of range, or an invalid demonstrated action
    (naming row and step).

    Example:
      >>> m = FiniteMDP(np.ones((1, 2, 1)), np.zeros((1, 2, 1)), 0.9, np.ones(1), np.zeros(1, bool), np.array([[True, False]]))
      >>> check_trajectories(m, Trajectories([[0, 0]], [[0, 1]], [[True, True]]))
      Traceback (most recent call last):
      ...
      coadapt.errors.InputError: Trajectories.action[0, 1]: action 1 is not valid in state 0
    """
    state, action, mask = (np.asarray(a) for a in demos)
    if state.ndim != 2 or state.shape != action.shape or state.shape != mask.shape:
        raise InputError(f"Trajectories: state, action and mask must share one shape [N, T], got "
                         f"{state.shape}, {action.shape}, {mask.shape}")
    if mask.dtype != bool:
        raise InputError(f"Trajectories.mask: expected a bool array, got dtype {mask.dtype}")
    for name, arr in (("state", state), ("action", action)):
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise InputError(f"Trajectories.{name}: expected integer indices, got dtype {arr.dtype}")
    gaps = np.argwhere(mask[:, 1:] & ~mask[:, :-1])
    if prefix and gaps.size:
        raise InputError(f"Trajectories.mask[{gaps[0][0]}]: real steps must be a prefix of the row (step {gaps[0][1] + 1} "
                         f"follows padding)")
    state, action = state.astype(np.int64), action.astype(np.int64)
    for name, arr, n in (("state", state, mdp.num_states), ("action", action, mdp.num_actions)):
        bad = np.argwhere(mask & ((arr < 0) | (arr >= n)))
        if bad.size:
            i, t = bad[0]
            raise InputError(f"Trajectories.{name}[{i}, {t}]: index {arr[i, t]} out of range [0, {n})")
    valid = np.asarray(mdp.valid)
    bad = np.argwhere(mask & ~valid[np.where(mask, state, 0), np.where(mask, action, 0)])
    if bad.size:
        i, t = bad[0]
        raise InputError(f"Trajectories.action[{i}, {t}]: action {action[i, t]} is not valid in state {state[i, t]}")
    if not mask.any():
        raise InputError("Trajectories: no demonstrated step (the mask is all False)")
    return Trajectories(state.astype(np.int32), action.astype(np.int32), mask)


# ------------------------------------------------------------------ kernels


def _reward(mdp: FiniteMDP, w):
    """``[S, A]`` ``phi(s, a) . w``."""
    return jnp.einsum("saf,f->sa", mdp.features, w, precision=_HI)


def _q_from_v(reward, transition, discount, terminal, v):
    """``[S, A]`` ``R + gamma P v``, 0 in terminal states (not yet masked by validity)."""
    q = reward + discount * jnp.einsum("sat,t->sa", transition, v, precision=_HI)
    return jnp.where(terminal[:, None], jnp.zeros((), q.dtype), q)


def _usable(valid, terminal):
    """Valid actions, and every action of a terminal state (whose q is 0), so no row is all ``-inf``."""
    return valid | terminal[:, None]


def _soft_backup(reward, transition, discount, valid, terminal, v):
    q = _q_from_v(reward, transition, discount, terminal, v)
    lse = jax.nn.logsumexp(jnp.where(_usable(valid, terminal), q, -jnp.inf), axis=1)
    return jnp.where(terminal, jnp.zeros((), q.dtype), lse)


def _hard_backup(reward, transition, discount, valid, terminal, v):
    q = _q_from_v(reward, transition, discount, terminal, v)
    best = jnp.where(_usable(valid, terminal), q, -jnp.inf).max(axis=1)
    return jnp.where(terminal, jnp.zeros((), q.dtype), best)


def _iterate(backup, reward, transition, discount, valid, terminal, tol, max_iterations):
    """``(v, iterations, residual)``: ``v <- backup(v)`` from 0 until the change is small."""
    v0 = jnp.zeros(reward.shape[0], reward.dtype)
    big = jnp.asarray(jnp.inf, reward.dtype)

    def cond(c):
        v, i, res = c
        return (res > tol * jnp.maximum(1.0, jnp.abs(v).max())) & (i < max_iterations)

    def body(c):
        v, i, _ = c
        v_new = backup(reward, transition, discount, valid, terminal, v)
        return v_new, i + 1, jnp.abs(v_new - v).max()

    return jax.lax.while_loop(cond, body, (v0, jnp.asarray(0, jnp.int32), big))


def _policy_matrix(policy, transition, terminal):
    """``[S, S]`` ``P_pi(s, s') = sum_a pi(a | s) P(s' | s, a)``, terminal rows zero."""
    p_pi = jnp.einsum("sa,sat->st", policy, transition, precision=_HI)
    return jnp.where(terminal[:, None], jnp.zeros((), p_pi.dtype), p_pi)


def _occupancy(p_pi, discount, start):
    """``d = (I - gamma P_pi^T)^-1 start``: ``sum_t gamma^t start^T P_pi^t``."""
    eye = jnp.eye(p_pi.shape[0], dtype=p_pi.dtype)
    return jnp.linalg.solve(eye - discount * p_pi.T, start)


def _soft_policy(q, v, valid, terminal):
    usable = _usable(valid, terminal)
    logits = jnp.where(usable & ~terminal[:, None], q - v[:, None], -jnp.inf)
    uniform = jnp.where(valid, 1.0, 0.0) / jnp.maximum(valid.sum(axis=1, keepdims=True), 1)
    uniform = jnp.where(valid.any(axis=1, keepdims=True), uniform, 1.0 / valid.shape[1]).astype(q.dtype)
    return jnp.where(terminal[:, None], uniform, jnp.exp(logits))


def _greedy_policy(q, valid, terminal):
    usable = _usable(valid, terminal)
    pick = jnp.argmax(jnp.where(usable, q, -jnp.inf), axis=1)
    return jax.nn.one_hot(pick, q.shape[1], dtype=q.dtype)


@jax.custom_vjp
def _soft_fixed_point(reward, transition, discount, valid, terminal, tol, max_iterations):
    """The soft value ``v [S]`` (and its sweeps and residual), differentiated implicitly."""
    return _iterate(_soft_backup, reward, transition, discount, valid, terminal, tol, max_iterations)


def _soft_fixed_point_fwd(reward, transition, discount, valid, terminal, tol, max_iterations):
    out = _soft_fixed_point(reward, transition, discount, valid, terminal, tol, max_iterations)
    return out, (reward, transition, discount, valid, terminal, out[0])


def _soft_fixed_point_bwd(res, cotangent):
    """Implicit function theorem at ``v = B(v)``: ``u = (I - gamma P_pi^T)^-1 v_bar`` (the visitation
    solve started from ``v_bar``), then ``R_bar = u pi``, ``P_bar = gamma u pi v'``, ``gamma_bar = u pi P v``."""
    reward, transition, discount, valid, terminal, v = res
    v_bar = cotangent[0]
    q = _q_from_v(reward, transition, discount, terminal, v)
    pi = jnp.where(terminal[:, None], 0.0, _soft_policy(q, v, valid, terminal)).astype(v.dtype)
    u = _occupancy(_policy_matrix(pi, transition, terminal), discount, v_bar)
    weight = u[:, None] * pi  # [S, A], zero in terminal states
    r_bar = weight
    p_bar = discount * weight[:, :, None] * v[None, None, :]
    g_bar = jnp.sum(weight * jnp.einsum("sat,t->sa", transition, v, precision=_HI))
    return r_bar, p_bar, jnp.asarray(g_bar, jnp.result_type(discount)), None, None, None, None


_soft_fixed_point.defvjp(_soft_fixed_point_fwd, _soft_fixed_point_bwd)


def _as_arrays(mdp: FiniteMDP, weights):
    """Inside the jitted kernels: the discount and the weights in the features' dtype."""
    dtype = jnp.result_type(mdp.features)
    return mdp._replace(discount=jnp.asarray(mdp.discount, dtype)), jnp.asarray(weights, dtype)


def _soft_values(mdp: FiniteMDP, w, tol, max_iterations):
    mdp, w = _as_arrays(mdp, w)
    reward = _reward(mdp, w)
    v, it, res = _soft_fixed_point(reward, mdp.transition, mdp.discount, mdp.valid, mdp.terminal,
                                   jnp.asarray(tol, reward.dtype), max_iterations)
    q = _q_from_v(reward, mdp.transition, mdp.discount, mdp.terminal, v)
    q = jnp.where(mdp.valid, q, -jnp.inf)
    policy = _soft_policy(q, v, mdp.valid, mdp.terminal)
    ok = res <= tol * jnp.maximum(1.0, jnp.abs(v).max())
    return Values(q, v, policy, it, res, ok)


def _hard_values(mdp: FiniteMDP, w, tol, max_iterations):
    mdp, w = _as_arrays(mdp, w)
    reward = _reward(mdp, w)
    v, it, res = _iterate(_hard_backup, reward, mdp.transition, mdp.discount, mdp.valid, mdp.terminal,
                          jnp.asarray(tol, reward.dtype), max_iterations)
    q = _q_from_v(reward, mdp.transition, mdp.discount, mdp.terminal, v)
    policy = _greedy_policy(q, mdp.valid, mdp.terminal)
    ok = res <= tol * jnp.maximum(1.0, jnp.abs(v).max())
    return Values(jnp.where(mdp.valid, q, -jnp.inf), v, policy, it, res, ok)


def _visitation(mdp: FiniteMDP, policy):
    mdp, _ = _as_arrays(mdp, 0.0)
    policy = jnp.asarray(policy, mdp.discount.dtype)
    d = _occupancy(_policy_matrix(policy, mdp.transition, mdp.terminal), mdp.discount,
                   jnp.asarray(mdp.initial, policy.dtype))
    sa = jnp.where(mdp.terminal[:, None], jnp.zeros((), policy.dtype), d[:, None] * policy)
    return Visitation(d, sa, jnp.einsum("sa,saf->f", sa, mdp.features, precision=_HI))


_soft_jit = jax.jit(_soft_values)
_hard_jit = jax.jit(_hard_values)
_visitation_jit = jax.jit(_visitation)


def _count(n, where: str):
    """A positive iteration cap, checked (passed to the kernels traced: another cap compiles nothing)."""
    if not _concrete(n):
        return n
    if int(n) < 1 or int(n) != n:
        raise InputError(f"{where}: max_iterations must be a positive integer, got {n}")
    return int(n)


def _warn_values(result: Values, what: str, max_iterations: int) -> None:
    if _concrete(result) and not bool(result.converged):
        warnings.warn(f"{what}: not converged after {max_iterations} sweeps (last change {float(result.residual):.3g}); "
                      "raise max_iterations or tol", ConvergenceWarning, stacklevel=3)


# ------------------------------------------------------------------ public solvers


def value_iteration(mdp: FiniteMDP, weights, *, tol: float = 1e-6, max_iterations: int = 10_000) -> Values:
    """Optimal values by value iteration (jitted, ``lax.while_loop``), from ``V = 0``.

    ``V(s) = max_{a valid} R(s, a) + gamma sum_s' P(s' | s, a) V(s')``, ``V = 0`` in terminal
    states, until the sup-norm change is at most ``tol * max(1, |V|_inf)`` (then
    ``|V - V*|_inf <= gamma / (1 - gamma)`` times that change).

    Args:
      mdp: the `FiniteMDP`.
      weights: ``[F]`` reward weights.
      tol: relative tolerance of the change.
      max_iterations: cap on the sweeps (traced: another cap compiles nothing); a `coadapt.errors.ConvergenceWarning` when hit.

    Returns:
      `Values` with the greedy policy (one-hot ``[S, A]``, the first best action).

    Example:
      >>> # state 0: action 0 stays (reward 0), action 1 ends the episode (reward 1); state 1 is terminal
      >>> p = np.array([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]])
      >>> m = FiniteMDP(p, np.array([[[0.0], [1.0]], [[0.0], [0.0]]]), 0.9, np.array([1.0, 0.0]),
      ...               np.array([False, True]), np.ones((2, 2), bool))
      >>> r = value_iteration(m, np.array([1.0]))
      >>> r.v.tolist(), r.policy[0].tolist()
      ([1.0, 0.0], [0.0, 1.0])
    """
    mdp = check_mdp(mdp)
    w = _check_weights(mdp, weights, "value_iteration")
    out = _hard_jit(mdp, w, tol, _count(max_iterations, "value_iteration"))
    _warn_values(out, "value_iteration", max_iterations)
    return out


def soft_value_iteration(mdp: FiniteMDP, weights, *, tol: float = 1e-6, max_iterations: int = 10_000) -> Values:
    """Soft (maximum-causal-entropy) values, infinite horizon, discounted (jitted, ``lax.while_loop``).

    ``V(s) = log sum_{a valid} exp Q(s, a)``, ``Q(s, a) = R(s, a) + gamma sum_s' P(s' | s, a) V(s')``,
    ``V = 0`` in terminal states, from ``V = 0`` until the sup-norm change is at most
    ``tol * max(1, |V|_inf)``; the soft policy is ``exp(Q - V)``. ``V`` is differentiable in
    the weights and the transitions: its gradient is taken by the implicit function theorem
    at the fixed point (one linear solve), not through the loop, so
    ``grad_w sum_s rho(s) V(s)`` is the feature expectation of the soft policy from ``rho``.

    Args:
      mdp: the `FiniteMDP`.
      weights: ``[F]`` reward weights.
      tol: relative tolerance of the change.
      max_iterations: cap on the sweeps (traced: another cap compiles nothing); a `coadapt.errors.ConvergenceWarning` when hit.

    Returns:
      `Values` with the soft policy.

    Example:
      >>> # one state, two actions that both end the episode, rewards 0 and log(3)
      >>> m = FiniteMDP(np.array([[[0.0, 1.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]]),
      ...               np.array([[[0.0], [np.log(3.0)]], [[0.0], [0.0]]]), 0.9, np.array([1.0, 0.0]),
      ...               np.array([False, True]), np.ones((2, 2), bool))
      >>> r = soft_value_iteration(m, np.array([1.0]))
      >>> round(float(r.v[0]), 5), [round(p, 3) for p in r.policy[0].tolist()]   # log(1 + 3)
      (1.38629, [0.25, 0.75])
    """
    mdp = check_mdp(mdp)
    w = _check_weights(mdp, weights, "soft_value_iteration")
    out = _soft_jit(mdp, w, tol, _count(max_iterations, "soft_value_iteration"))
    _warn_values(out, "soft_value_iteration", max_iterations)
    return out


def _policy_probs(mdp: FiniteMDP, policy):
    """A policy as ``[S, A]`` probabilities: given so, or int ``[S]`` actions made one-hot; checked."""
    if not _concrete(policy):
        return policy
    pol = np.asarray(policy)
    if pol.shape == (mdp.num_states,) and np.issubdtype(pol.dtype, np.integer):
        if ((pol < 0) | (pol >= mdp.num_actions)).any():
            raise InputError(f"visitation: policy actions must lie in [0, {mdp.num_actions})")
        pol = np.eye(mdp.num_actions)[pol]
    if pol.shape != (mdp.num_states, mdp.num_actions):
        raise InputError(f"visitation: policy must be [S, A] = {(mdp.num_states, mdp.num_actions)} probabilities "
                         f"or int [S] actions, got shape {pol.shape}")
    live = ~np.asarray(mdp.terminal)
    valid = np.asarray(mdp.valid)
    bad = np.argwhere(live[:, None] & ~valid & (pol != 0))
    if bad.size:
        raise InputError(f"visitation: policy[{bad[0][0]}, {bad[0][1]}] puts mass on an invalid action")
    sums = pol.sum(axis=1)
    bad = np.flatnonzero(live & ((np.abs(sums - 1.0) > 1e-4) | (pol < 0).any(axis=1)))
    if bad.size:
        raise InputError(f"visitation: policy[{bad[0]}] is not a distribution (sums to {sums[bad[0]]:.6g})")
    return pol


def visitation(mdp: FiniteMDP, policy) -> Visitation:
    """Discounted state and state-action occupancies and feature expectations of a policy, exactly.

    ``d = rho_0 + gamma P_pi^T d`` solved directly (``P_pi(s, s') = sum_a pi(a | s) P(s' | s, a)``,
    zero rows for terminal states), ``d(s, a) = d(s) pi(a | s)`` off terminal states and
    ``mu = sum_{s,a} d(s, a) phi(s, a) = E[sum_t gamma^t phi(s_t, a_t)]`` (thesis Eq. 5.4).

    Args:
      mdp: the `FiniteMDP`.
      policy: ``[S, A]`` action probabilities (soft or one-hot), or int ``[S]`` actions.

    Returns:
      `Visitation`.

    Example:
      >>> # stay in state 0 with reward 1 each step for ever: mu = 1 / (1 - 0.5)
      >>> m = FiniteMDP(np.array([[[1.0, 0.0]], [[0.0, 1.0]]]), np.array([[[1.0]], [[0.0]]]), 0.5,
      ...               np.array([1.0, 0.0]), np.array([False, True]), np.ones((2, 1), bool))
      >>> visitation(m, np.array([0, 0])).features.tolist()
      [2.0]
    """
    mdp = check_mdp(mdp)
    return _visitation_jit(mdp, _policy_probs(mdp, policy))


def optimal_actions(values: Values, valid=None, *, atol: float = 1e-6) -> jax.Array:
    """bool ``[S, A]``: the actions whose ``Q`` is within ``atol`` of the best valid one.

    Args:
      values: `Values` (from `value_iteration`); invalid actions have ``q = -inf``.
      valid: optional bool ``[S, A]`` to intersect with.
      atol: absolute tolerance.

    Example:
      >>> v = Values(jnp.array([[1.0, 1.0 - 1e-8, 0.0]]), jnp.array([1.0]), None, 0, 0.0, True)
      >>> optimal_actions(v).tolist()
      [[True, True, False]]
    """
    q = jnp.asarray(values.q)
    out = q >= q.max(axis=1, keepdims=True) - atol
    out = out & jnp.isfinite(q)
    return out if valid is None else out & jnp.asarray(valid)


# ------------------------------------------------------------------ demonstrations


def empirical_feature_expectations(mdp: FiniteMDP, demos: Trajectories) -> jax.Array:
    """``mu_hat = 1/N sum_i sum_t gamma^t phi(s_t^i, a_t^i)`` (thesis Eq. 5.5), ``[F]``.

    ``t`` is the column of the step; ``N`` counts the rows with at least one real step; steps
    in terminal states add nothing. Demonstrations should end in a terminal state (a cut-off
    one lacks its tail, which biases ``mu_hat`` low).

    Example:
      >>> m = FiniteMDP(np.array([[[1.0, 0.0]], [[0.0, 1.0]]]), np.array([[[1.0]], [[0.0]]]), 0.5,
      ...               np.array([1.0, 0.0]), np.array([False, True]), np.ones((2, 1), bool))
      >>> empirical_feature_expectations(m, Trajectories([[0, 0], [0, 0]], [[0, 0], [0, 0]], [[True, True], [True, False]])).tolist()
      [1.25]
    """
    per, dtype = _per_demonstration_features(mdp, demos)
    return jnp.asarray(per.sum(axis=0) / max(per.shape[0], 1), dtype=dtype)


def feature_expectation_stderr(mdp: FiniteMDP, demos: Trajectories) -> np.ndarray:
    """float64 ``[F]``: the standard error of `empirical_feature_expectations` over demonstrations.

    The sample standard deviation of the per-demonstration sums ``sum_t gamma^t phi(s_t, a_t)``
    over ``sqrt(N)`` (0 with a single demonstration).

    Example:
      >>> m = FiniteMDP(np.array([[[1.0, 0.0]], [[0.0, 1.0]]]), np.array([[[1.0]], [[0.0]]]), 0.5,
      ...               np.array([1.0, 0.0]), np.array([False, True]), np.ones((2, 1), bool))
      >>> feature_expectation_stderr(m, Trajectories([[0, 0], [0, 0]], [[0, 0], [0, 0]], [[True, True], [True, False]])).tolist()
      [0.25]
    """
    per, _ = _per_demonstration_features(mdp, demos)
    if per.shape[0] < 2:
        return np.zeros(per.shape[1])
    return per.std(axis=0, ddof=1) / np.sqrt(per.shape[0])


def _per_demonstration_features(mdp: FiniteMDP, demos: Trajectories) -> np.ndarray:
    """``(float64 [N', F], dtype)``: ``sum_t gamma^t phi(s_t, a_t)`` of each demonstration with a real
    step, and the checked MDP's feature dtype."""
    mdp = check_mdp(mdp)
    demos = check_trajectories(mdp, demos)
    phi = np.asarray(mdp.features, np.float64)
    live = demos.mask & ~np.asarray(mdp.terminal)[demos.state]
    disc = float(mdp.discount) ** np.arange(demos.state.shape[1], dtype=np.float64)
    per = np.einsum("nt,ntf->nf", np.where(live, disc[None, :], 0.0), phi[demos.state, demos.action])
    return per[demos.mask.any(axis=1)], np.asarray(mdp.features).dtype


def initial_distribution(num_states: int, demos: Trajectories) -> np.ndarray:
    """float64 ``[S]``: how often each state opens a demonstration (rows with a real step).

    Example:
      >>> initial_distribution(3, Trajectories([[0, 1], [2, 1]], [[0, 0], [0, 0]], [[True, True], [True, False]])).tolist()
      [0.5, 0.0, 0.5]
    """
    state, mask = np.asarray(demos.state), np.asarray(demos.mask, bool)
    rows = mask[:, 0]
    if not rows.any():
        raise InputError("initial_distribution: no demonstration has a first step")
    if ((state[rows, 0] < 0) | (state[rows, 0] >= num_states)).any():
        raise InputError(f"initial_distribution: a first state is out of range [0, {num_states})")
    return np.bincount(state[rows, 0], minlength=num_states).astype(np.float64) / rows.sum()


def _demo_log_likelihood(mdp, w, state, action, weight, tol, max_iterations):
    values = _soft_values(mdp, w, tol, max_iterations)
    logp = values.q[state, action] - values.v[state]
    return jnp.sum(jnp.where(weight > 0, weight * logp, 0.0))


_demo_ll_jit = jax.jit(_demo_log_likelihood)


def demo_log_likelihood(mdp: FiniteMDP, weights, demos: Trajectories, *, tol: float = 1e-6,
                        max_iterations: int = 10_000) -> jax.Array:
    """``1/N sum_i sum_t gamma^t log pi_w(a_t^i | s_t^i)`` under the soft policy of ``weights``.

    Differentiable in ``weights`` (through the soft value iteration). With deterministic
    transitions, demonstrations that end in terminal states and ``initial`` their first-state
    distribution it equals `maxent_objective` with ``l2 = 0``.

    Example:
      >>> m = FiniteMDP(np.array([[[0.0, 1.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]]),
      ...               np.array([[[0.0], [np.log(3.0)]], [[0.0], [0.0]]]), 0.9, np.array([1.0, 0.0]),
      ...               np.array([False, True]), np.ones((2, 2), bool))
      >>> round(float(demo_log_likelihood(m, np.array([1.0]), Trajectories([[0]], [[1]], [[True]]))), 5)   # log 0.75
      -0.28768
    """
    mdp = check_mdp(mdp)
    demos = check_trajectories(mdp, demos)
    w = _check_weights(mdp, weights, "demo_log_likelihood")
    gamma = float(mdp.discount)
    disc = gamma ** np.arange(demos.state.shape[1], dtype=np.float64)
    live = demos.mask & ~np.asarray(mdp.terminal)[demos.state]
    rows = max(int(demos.mask.any(axis=1).sum()), 1)
    weight = np.where(live, disc[None, :], 0.0) / rows
    return _demo_ll_jit(mdp, w, demos.state, demos.action, weight, tol,
                        _count(max_iterations, "demo_log_likelihood"))


# ------------------------------------------------------------------ maximum entropy IRL


def _dual(mdp, w, mu_demo, l2, tol, max_iterations):
    mdp, w = _as_arrays(mdp, w)
    mu_demo = jnp.asarray(mu_demo, w.dtype)
    reward = _reward(mdp, w)
    v, _, _ = _soft_fixed_point(reward, mdp.transition, mdp.discount, mdp.valid, mdp.terminal,
                                jnp.asarray(tol, reward.dtype), max_iterations)
    start = jnp.asarray(mdp.initial, v.dtype)
    return jnp.dot(w, mu_demo, precision=_HI) - jnp.dot(start, v, precision=_HI) - 0.5 * l2 * jnp.dot(w, w)


def _analytic_gradient(mdp, w, mu_demo, l2, tol, max_iterations):
    mdp, w = _as_arrays(mdp, w)
    mu_demo = jnp.asarray(mu_demo, w.dtype)
    values = _soft_values(mdp, w, tol, max_iterations)
    mu = _visitation(mdp, values.policy).features
    return mu_demo - mu - l2 * w, mu


_dual_jit = jax.jit(_dual)
_analytic_jit = jax.jit(_analytic_gradient)


def _prepare(mdp, weights, mu_demo, where):
    mdp = check_mdp(mdp)
    return mdp, _check_weights(mdp, weights, where), _check_weights(mdp, mu_demo, where + " (mu_demo)")


def maxent_objective(mdp: FiniteMDP, weights, mu_demo, *, l2: float = 0.0, tol: float = 1e-6,
                     max_iterations: int = 10_000) -> jax.Array:
    """The MaxEnt IRL dual ``g(w) = w . mu_hat - rho_0 . V_w - l2 / 2 |w|^2`` (concave in ``w``).

    ``V_w`` is the soft value (`soft_value_iteration`); ``jax.grad`` of this function is
    ``mu_hat - mu_soft(w) - l2 w`` (`maxent_gradient` computes the same analytically).

    Example:
      >>> m = FiniteMDP(np.array([[[0.0, 1.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]]),
      ...               np.array([[[0.0], [1.0]], [[0.0], [0.0]]]), 0.9, np.array([1.0, 0.0]),
      ...               np.array([False, True]), np.ones((2, 2), bool))
      >>> g = jax.grad(lambda w: maxent_objective(m, w, jnp.array([0.75])))(jnp.array([0.0]))
      >>> g.tolist()   # mu_hat - mu_soft(0) = 0.75 - 0.5
      [0.25]
    """
    mdp, w, mu = _prepare(mdp, weights, mu_demo, "maxent_objective")
    return _dual_jit(mdp, w, mu, l2, tol, _count(max_iterations, "maxent_objective"))


def maxent_gradient(mdp: FiniteMDP, weights, mu_demo, *, l2: float = 0.0, tol: float = 1e-6,
                    max_iterations: int = 10_000) -> jax.Array:
    """The analytic feature-matching gradient ``mu_hat - mu_soft(w) - l2 w`` of `maxent_objective`.

    ``mu_soft(w)`` is the feature expectation of the soft policy (`visitation`, one linear solve).

    Example:
      >>> m = FiniteMDP(np.array([[[0.0, 1.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]]),
      ...               np.array([[[0.0], [1.0]], [[0.0], [0.0]]]), 0.9, np.array([1.0, 0.0]),
      ...               np.array([False, True]), np.ones((2, 2), bool))
      >>> maxent_gradient(m, np.array([0.0]), np.array([0.75])).tolist()
      [0.25]
    """
    mdp, w, mu = _prepare(mdp, weights, mu_demo, "maxent_gradient")
    return _analytic_jit(mdp, w, mu, l2, tol, _count(max_iterations, "maxent_gradient"))[0]


@partial(jax.jit, static_argnames=("optimizer",))
def _maxent_fit(mdp, mu_demo, w0, l2, learning_rate, gtol, vi_tol, optimizer, max_iterations, vi_max_iterations):
    """The optimiser loop: evaluate ``(value, grad)`` at ``w_j``; stop there if ``|grad| <= gtol``, ``j`` is
    the cap or the last step stalled; else step to ``w_{j+1}``. One traced gradient, so one compile of it."""
    mdp, w0 = _as_arrays(mdp, w0)
    mu_demo = jnp.asarray(mu_demo, w0.dtype)

    def loss(w):
        return -_dual(mdp, w, mu_demo, l2, vi_tol, vi_max_iterations)

    if optimizer == "lbfgs":
        # accept steps within rounding of the objective: in float32 its changes near the optimum
        # fall below the resolution long before the gradient meets gtol
        slack = 16 * jnp.finfo(w0.dtype).eps * (1.0 + jnp.abs(loss(w0)))
        tx = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=30, atol=slack))
    else:
        tx = optax.with_extra_args_support(optax.adam(learning_rate))
    nan = jnp.full((), jnp.nan, w0.dtype)

    def cond(c):
        return ~c[-1]

    def body(c):
        w, state, j, _, _, stalled, _ = c
        value, grad = jax.value_and_grad(loss)(w)
        stop = (jnp.abs(grad).max() <= gtol) | (j >= max_iterations) | stalled | ~jnp.isfinite(value)
        updates, new_state = tx.update(grad, state, w, value=value, grad=grad, value_fn=loss)
        w_next = jnp.where(stop, w, optax.apply_updates(w, updates))
        state = jax.tree_util.tree_map(lambda old, new: jnp.where(stop, old, new), state, new_state)
        return w_next, state, jnp.where(stop, j, j + 1), value, grad, ~stop & jnp.all(w_next == w), stop

    w, _, it, value, grad, _, _ = jax.lax.while_loop(
        cond, body, (w0, tx.init(w0), jnp.asarray(0, jnp.int32), nan, jnp.full_like(w0, jnp.nan),
                     jnp.asarray(False), jnp.asarray(False)))
    g = -grad
    mu_model = mu_demo - g - l2 * w
    gnorm = jnp.abs(g).max()
    return MaxEntResult(w, -value, gnorm, jnp.abs(mu_demo - mu_model).max(), mu_demo, mu_model, it, gnorm <= gtol)


def maxent_irl(
    mdp: FiniteMDP,
    demos: Trajectories,
    *,
    l2: float = 0.0,
    optimizer: str = "lbfgs",
    learning_rate: float = 0.05,
    gtol: float = 1e-4,
    max_iterations: int = 200,
    init=None,
    vi_tol: float = 1e-6,
    vi_max_iterations: int = 10_000,
) -> MaxEntResult:
    """Maximum-causal-entropy IRL, discounted and infinite horizon (module docstring).

    Maximises ``g(w) = w . mu_hat - rho_0 . V_w - l2 / 2 |w|^2`` with optax, in one jitted
    ``lax.while_loop``; the gradient ``mu_hat - mu_soft(w) - l2 w`` comes from ``jax.grad``
    through the soft value iteration (implicit differentiation of its fixed point). ``rho_0``
    is ``mdp.initial``: it should be the distribution of the demonstrations' first states
    (`initial_distribution`). Without ``l2`` the optimum exists only when ``mu_hat`` is the
    feature expectation of some policy with full support; demonstrations that no policy of the
    MDP reproduces make the weights grow without bound (use ``l2 > 0``).

    Args:
      mdp: the `FiniteMDP`.
      demos: the demonstrations (`Trajectories`).
      l2: L2 penalty ``l2 / 2 |w|^2``.
      optimizer: ``"lbfgs"`` or ``"adam"`` (`OPTIMIZERS`).
      learning_rate: Adam's step size (L-BFGS uses a line search).
      gtol: stop when ``|grad g|_inf <= gtol``.
      max_iterations: optimiser steps (traced); a `coadapt.errors.ConvergenceWarning` when
        ``gtol`` is not met by then, or the optimiser stalls.
      init: ``[F]`` starting weights (default zeros: the uniform soft policy).
      vi_tol, vi_max_iterations: the soft value iteration's tolerance and sweeps.

    Returns:
      `MaxEntResult`.

    Example:
      >>> # a chain 0 -> 1 -> 2 (terminal): "go" (feature 1) or "stay"; demonstrations always go
      >>> p = np.zeros((3, 2, 3)); p[0, 0, 1] = p[1, 0, 2] = p[2, :, 2] = 1.0; p[0, 1, 0] = p[1, 1, 1] = 1.0
      >>> phi = np.zeros((3, 2, 1)); phi[:2, 0, 0] = 1.0
      >>> m = FiniteMDP(p, phi, 0.9, np.array([1.0, 0.0, 0.0]), np.array([False, False, True]), np.ones((3, 2), bool))
      >>> r = maxent_irl(m, Trajectories([[0, 1]], [[0, 0]], [[True, True]]), l2=0.1)
      >>> bool(r.converged), float(r.weights[0]) > 1.0
      (True, True)
    """
    mdp = check_mdp(mdp)
    if optimizer not in OPTIMIZERS:
        raise InputError(f"maxent_irl: optimizer {optimizer!r} (expected one of: {', '.join(OPTIMIZERS)})")
    if l2 < 0 or gtol <= 0 or learning_rate <= 0 or int(max_iterations) < 1:
        raise InputError(f"maxent_irl: need l2 >= 0, gtol > 0, learning_rate > 0, max_iterations >= 1 "
                         f"(got {l2}, {gtol}, {learning_rate}, {max_iterations})")
    mu_demo = empirical_feature_expectations(mdp, demos)
    w0 = np.zeros(mdp.num_features) if init is None else init
    mdp, w0, mu_demo = _prepare(mdp, w0, mu_demo, "maxent_irl")
    out = _maxent_fit(mdp, mu_demo, w0, float(l2), float(learning_rate), float(gtol), float(vi_tol), optimizer,
                      _count(max_iterations, "maxent_irl"), _count(vi_max_iterations, "maxent_irl (vi_max_iterations)"))
    if not bool(out.converged):
        warnings.warn(f"maxent_irl: not converged after {int(out.iterations)} iterations: |grad|_inf = "
                      f"{float(out.grad_norm):.3g} > gtol = {gtol:g} (feature gap {float(out.feature_gap):.3g}); "
                      "raise max_iterations, or l2 if the weights grow without bound", ConvergenceWarning, stacklevel=2)
    return out


# ------------------------------------------------------------------ projection (Abbeel and Ng)


def _best_response(mdp, w, tol, max_iterations):
    """The optimal policy of ``w`` and its feature expectations, by the two compiled kernels."""
    values = _hard_jit(mdp, w, tol, max_iterations)
    return jnp.argmax(values.policy, axis=1), _visitation_jit(mdp, values.policy).features, values.converged


def _affine_minimiser(points):
    """``alpha`` with ``sum alpha = 1`` minimising ``|alpha @ points|`` (least squares on the KKT system)."""
    k = points.shape[0]
    kkt = np.zeros((k + 1, k + 1))
    kkt[:k, :k] = points @ points.T
    kkt[:k, k] = kkt[k, :k] = 1.0
    rhs = np.zeros(k + 1)
    rhs[k] = 1.0
    return np.linalg.lstsq(kkt, rhs, rcond=None)[0][:k]


def min_norm_point(points, *, tol: float = 1e-12) -> np.ndarray:
    """``lambda [K]`` on the simplex minimising ``|lambda @ points|``: Wolfe's (1976) algorithm.

    The exact nearest point of the convex hull of ``points [K, F]`` to the origin, in
    finitely many steps (float64): the QP of thesis Eq. 5.6 after shifting by ``mu_hat``.

    Example:
      >>> lam = min_norm_point(np.array([[1.0, 1.0], [1.0, -1.0], [3.0, 0.0]]))
      >>> [round(x, 6) for x in lam.tolist()]   # the midpoint of the first two, (1, 0)
      [0.5, 0.5, 0.0]
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[0] < 1:
        raise InputError(f"min_norm_point: points must be [K, F] with K >= 1, got shape {pts.shape}")
    norms = np.einsum("kf,kf->k", pts, pts)
    scale = max(float(norms.max()), 1e-300)
    active = [int(np.argmin(norms))]
    lam = np.ones(1)
    x = pts[active[0]].copy()
    for _ in range(50 * (pts.shape[0] + pts.shape[1]) + 50):
        dots = pts @ x
        j = int(np.argmin(dots))
        if x @ x - dots[j] <= tol * scale or j in active:
            break
        active.append(j)
        lam = np.append(lam, 0.0)
        while True:  # minor cycles: move towards the affine minimiser while staying in the hull
            alpha = _affine_minimiser(pts[active])
            if (alpha > tol).all():
                lam = alpha
                break
            drop = (alpha <= tol) & (lam - alpha > 0)
            theta = min(1.0, float(np.min(lam[drop] / (lam[drop] - alpha[drop])))) if drop.any() else 1.0
            lam = theta * alpha + (1 - theta) * lam
            keep = lam > tol
            active = [a for a, k in zip(active, keep) if k]
            lam = lam[keep] / lam[keep].sum()
            if len(active) == 1:
                break
        x = lam @ pts[active]
    out = np.zeros(pts.shape[0])
    out[active] = lam
    return out


def _random_policy(valid, terminal, key):
    """int ``[S]``: a uniformly random valid action per state (any action in terminal states)."""
    usable = np.asarray(valid) | np.asarray(terminal)[:, None]
    u = np.asarray(jax.random.uniform(key, (usable.shape[0],)), np.float64)
    counts = usable.sum(axis=1)
    rank = np.minimum((u * counts).astype(np.int64), counts - 1)
    return np.array([np.flatnonzero(row)[k] for row, k in zip(usable, rank)], np.int32)


def projection_irl(
    mdp: FiniteMDP,
    demos: Trajectories,
    key,
    *,
    eps: float | None = None,
    max_iterations: int = 100,
    hull: str = "exact",
    output: str = "second-half",
    vi_tol: float = 1e-6,
    vi_max_iterations: int = 10_000,
) -> ProjectionResult:
    """Abbeel and Ng's apprenticeship learning, as thesis Sec. 5.5.3 describes it.

    1. ``pi^(0)``: a random deterministic policy (``key``); ``mu^(0) = mu(pi^(0))`` exactly.
    2. ``mu_bar`` = the point of the convex hull of ``mu^(0..i-1)`` nearest ``mu_hat``
       (Eq. 5.6: ``hull="exact"``, Wolfe's algorithm; ``hull="segment"``: Abbeel and Ng's
       projection of ``mu_hat`` onto the segment from the previous ``mu_bar`` to ``mu^(i-1)``),
       ``t^(i) = |mu_hat - mu_bar|``, ``w^(i) = (mu_hat - mu_bar) / t^(i)``.
    3. Stop when ``t^(i) <= eps``.
    4. ``pi^(i)``: the optimal policy of ``R = phi . w^(i)`` (`value_iteration`); ``mu^(i)``
       exactly (`visitation`). Back to 2.

    The reward (``output="second-half"``, the thesis) is the mean of the ``w^(i)`` whose
    policies were computed, over the second half of the iterations (``i > M // 2``);
    ``output="nearest"`` (not in the thesis) takes the ``w^(i)`` whose ``mu^(i)`` lies nearest
    ``mu_hat`` (see the module docstring for why). The loop also ends when the new optimal policy cannot
    bring the hull nearer (``w . (mu^(i) - mu_bar) <= 0``): then ``t`` is the distance from
    ``mu_hat`` to every policy's feature expectations and no iteration can lower it
    (``stationary``). A `coadapt.errors.ConvergenceWarning` when it ends with ``t > eps``.

    Args:
      mdp: the `FiniteMDP`.
      demos: the demonstrations (`Trajectories`); ``mdp.initial`` should be their first states.
      key: PRNG key for ``pi^(0)``.
      eps: the stopping distance (default: twice the norm of `feature_expectation_stderr`).
      max_iterations: the most policies after ``pi^(0)``.
      hull: ``"exact"`` or ``"segment"`` (`HULLS`).
      output: ``"second-half"`` or ``"nearest"`` (`OUTPUTS`).
      vi_tol, vi_max_iterations: the value iteration's tolerance and sweeps.

    Returns:
      `ProjectionResult`.

    Example:
      >>> p = np.zeros((3, 2, 3)); p[0, 0, 1] = p[1, 0, 2] = p[2, :, 2] = 1.0; p[0, 1, 0] = p[1, 1, 1] = 1.0
      >>> phi = np.zeros((3, 2, 1)); phi[:2, 0, 0] = 1.0
      >>> m = FiniteMDP(p, phi, 0.9, np.array([1.0, 0.0, 0.0]), np.array([False, False, True]), np.ones((3, 2), bool))
      >>> r = projection_irl(m, Trajectories([[0, 1]], [[0, 0]], [[True, True]]), jax.random.PRNGKey(0))
      >>> r.converged, r.policies[-1, :2].tolist(), bool(r.weights[0] > 0)
      (True, [0, 0], True)
    """
    mdp = check_mdp(mdp)
    if output not in OUTPUTS:
        raise InputError(f"projection_irl: output {output!r} (expected one of: {', '.join(OUTPUTS)})")
    if hull not in HULLS:
        raise InputError(f"projection_irl: hull {hull!r} (expected one of: {', '.join(HULLS)})")
    if (eps is not None and eps < 0) or int(max_iterations) < 1:
        raise InputError(f"projection_irl: need eps >= 0 and max_iterations >= 1 (got {eps}, {max_iterations})")
    mu_demo = np.asarray(empirical_feature_expectations(mdp, demos), np.float64)
    if eps is None:
        eps = 2.0 * float(np.linalg.norm(feature_expectation_stderr(mdp, demos)))
    sweeps = _count(vi_max_iterations, "projection_irl (vi_max_iterations)")
    pi0 = _random_policy(mdp.valid, mdp.terminal, key)
    policies = [pi0]
    mus = [np.asarray(_visitation_jit(mdp, np.eye(mdp.num_actions)[pi0]).features, np.float64)]
    lam = np.ones(1)
    weights, dists = [], []
    scale = max(1.0, float(np.abs(mu_demo).max()))
    converged = stationary = False
    for _ in range(int(max_iterations) + 1):
        if hull == "exact" or len(mus) == 1:
            lam = min_norm_point(np.stack(mus) - mu_demo)
        else:
            bar = lam @ np.stack(mus)  # the last policy's weight is still 0
            step = mus[-1] - bar
            denom = float(step @ step)
            c = 0.0 if denom == 0 else float(np.clip(step @ (mu_demo - bar) / denom, 0.0, 1.0))
            lam = (1 - c) * lam + c * np.eye(len(mus))[-1]
        bar = lam @ np.stack(mus)
        gap = mu_demo - bar
        t = float(np.linalg.norm(gap))
        w = gap / t if t > 0 else np.zeros_like(gap)
        weights.append(w)
        dists.append(t)
        if t <= eps:
            converged = True
            break
        if len(policies) > int(max_iterations):
            break
        pol, mu, ok = _best_response(mdp, w, float(vi_tol), sweeps)
        if not bool(ok):
            warnings.warn("projection_irl: value iteration did not converge; raise vi_max_iterations",
                          ConvergenceWarning, stacklevel=2)
        mu = np.asarray(mu, np.float64)
        policies.append(np.asarray(pol, np.int32))
        mus.append(mu)
        lam = np.append(lam, 0.0)
        if float(w @ (mu - bar)) <= 1e-6 * scale:
            stationary = True
            break
    num_m = len(policies) - 1
    computed = np.stack(weights[:num_m]) if num_m else np.stack(weights[:1])
    if not num_m:
        out_w = computed[0]
    elif output == "nearest":
        out_w = computed[int(np.argmin(np.linalg.norm(np.stack(mus[1:]) - mu_demo, axis=1)))]
    else:
        out_w = computed[num_m // 2:].mean(axis=0)
    result = ProjectionResult(
        weights=out_w, weight_history=np.stack(weights), distance=np.asarray(dists), mu_policies=np.stack(mus),
        policies=np.stack(policies), mixture=np.pad(lam, (0, len(mus) - len(lam))), mu_demo=mu_demo,
        iterations=num_m, converged=converged, stationary=stationary)
    if not converged:
        why = ("no policy brings the feature expectations nearer (the demonstrations lie that far from every "
               "policy of the MDP)") if stationary else f"max_iterations = {max_iterations} reached"
        warnings.warn(f"projection_irl: t = {dists[-1]:.3g} > eps = {eps:g} after {num_m} iterations: {why}",
                      ConvergenceWarning, stacklevel=2)
    return result


# ------------------------------------------------------------------ evaluation


def match_rate(mdp: FiniteMDP, weights, demos: Trajectories, *, where=None, atol: float = 1e-6, tol: float = 1e-6,
               max_iterations: int = 10_000) -> MatchReport:
    """How often the demonstrated action is optimal under the reward ``phi . weights``.

    A step counts when it is real (``mask``, and ``where`` when given) and its state has at
    least two valid actions; it *matches* when its action is among the optimal actions, those
    whose ``Q`` (`value_iteration`) is within ``atol`` of the best (demonstrators that break
    ties at random are matched by any of the tied actions).

    Args:
      mdp: the `FiniteMDP`.
      weights: ``[F]`` reward weights.
      demos: the demonstrations (`Trajectories`).
      where: optional bool ``[N, T]``: count only these steps (e.g. not the deviations).
      atol: the tolerance on ``Q`` that makes an action optimal.
      tol, max_iterations: the value iteration's.

    Example:
      >>> p = np.zeros((3, 2, 3)); p[0, 0, 1] = p[1, 0, 2] = p[2, :, 2] = 1.0; p[0, 1, 0] = p[1, 1, 1] = 1.0
      >>> phi = np.zeros((3, 2, 1)); phi[:2, 0, 0] = 1.0
      >>> m = FiniteMDP(p, phi, 0.9, np.array([1.0, 0.0, 0.0]), np.array([False, False, True]), np.ones((3, 2), bool))
      >>> match_rate(m, np.array([1.0]), Trajectories([[0, 1]], [[0, 1]], [[True, True]]))
      MatchReport(rate=0.5, distinct_rate=0.5, unique_rate=1.0, steps=2)
    """
    mdp = check_mdp(mdp)
    demos = check_trajectories(mdp, demos, prefix=False)
    if where is not None and np.shape(where) != demos.mask.shape:
        raise InputError(f"match_rate: where must have the demonstrations' shape {demos.mask.shape}, got {np.shape(where)}")
    values = value_iteration(mdp, weights, tol=tol, max_iterations=max_iterations)
    best = np.asarray(optimal_actions(values, mdp.valid, atol=atol))
    choice = np.asarray(mdp.valid).sum(axis=1) >= 2
    counted = demos.mask & choice[demos.state] & (True if where is None else np.asarray(where, bool))
    s, a = demos.state[counted], demos.action[counted]
    if s.size == 0:
        return MatchReport(float("nan"), float("nan"), float("nan"), 0)
    hit = best[s, a]
    pairs = np.unique(np.stack([s, a], axis=1), axis=0)
    return MatchReport(float(hit.mean()), float(best[pairs[:, 0], pairs[:, 1]].mean()),
                       float((best[s].sum(axis=1) == 1).mean()), int(s.size))
