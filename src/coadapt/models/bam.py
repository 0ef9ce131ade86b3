"""The bounded-memory adaptation model (BAM paper Sec. IV; SPEC section 3).

A person keeps the (human mode, robot mode) pairs of the last ``k`` steps of the
session; ``m_h`` and ``m_r`` are the most frequent modes in that history (ties go
to the most recent of the tied modes; an empty history gives the preferred mode).
With adaptability ``alpha`` and noise ``eps`` the person then acts by

    P(a_h = a) = (1 - eps) * (alpha [a = act(m_r)] + (1 - alpha) [a = act(m_h)]) + eps / |A_h|.

`action_probs` is the one definition of that policy: the simulator samples from it,
the numpyro models score with it (through `class_log_probs`), the online belief
update and the MOMDP builders tabulate it.

Letters: S sessions, T steps, P participants, K history length, H human actions,
C = H**3 step classes (act(m_h), act(m_r), a_h), Y values on an alpha grid.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

DEFAULT_ALPHA_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)
"""The BAM paper's discrete adaptability values: the planner's default grid and the ``grid`` prior's."""


def check_alpha_grid(grid) -> str | None:
    """What is wrong with an alpha grid (None when nothing): increasing, distinct values in [0, 1].

    Example:
      >>> check_alpha_grid((0.0, 1.5))
      'increasing values in [0, 1] expected'
    """
    g = list(grid)
    if not g or any(not 0.0 <= v <= 1.0 for v in g) or g != sorted(set(g)):
        return "increasing values in [0, 1] expected"
    return None


def action_probs(alpha, eps, human_mode_action, robot_mode_action, num_actions: int):
    """BAM's distribution over the human's actions.

    ``P(a) = (1 - eps) (alpha [a = act(m_r)] + (1 - alpha) [a = act(m_h)]) + eps / H``.
    All arguments broadcast against each other.

    Args:
      alpha: adaptability in [0, 1], any shape.
      eps: noise in [0, 1].
      human_mode_action: int, the action of the human's mode ``act(m_h)``.
      robot_mode_action: int, the human action of the robot's mode ``act(m_r)``.
      num_actions: H, the number of human actions (static).

    Returns:
      ``[..., H]`` probabilities that sum to one.

    Example:
      >>> p = action_probs(0.25, 0.1, 1, 0, 2)   # human prefers ccw (1), robot cw (0)
      >>> [round(float(v), 4) for v in p]
      [0.275, 0.725]
    """
    alpha = jnp.asarray(alpha)[..., None]
    eps = jnp.asarray(eps)[..., None]
    a = jnp.arange(num_actions)
    to_robot = (a == jnp.asarray(robot_mode_action)[..., None]).astype(alpha.dtype)
    to_own = (a == jnp.asarray(human_mode_action)[..., None]).astype(alpha.dtype)
    return (1.0 - eps) * (alpha * to_robot + (1.0 - alpha) * to_own) + eps / num_actions


# --- the bounded memory ---------------------------------------------------------------


class History(NamedTuple):
    """The last ``K`` (human mode, robot mode) pairs, oldest first.

    Attributes:
      human_modes: int32 ``[K]`` (-1 where empty or unrecognised).
      robot_modes: int32 ``[K]``.
    """

    human_modes: jax.Array
    robot_modes: jax.Array


def empty_history(k: int) -> History:
    """A history of length ``k`` with nothing in it.

    Raises:
      InputError: ``k < 1``.

    Example:
      >>> empty_history(2).human_modes.tolist()
      [-1, -1]
    """
    from coadapt.errors import InputError

    if k < 1:
        raise InputError(f"BAM history length k must be >= 1, got {k}")
    return History(jnp.full((k,), -1, jnp.int32), jnp.full((k,), -1, jnp.int32))


def push(history: History, human_mode, robot_mode) -> History:
    """Append one step's modes, dropping the oldest."""
    return History(
        jnp.concatenate([history.human_modes[1:], jnp.asarray(human_mode, jnp.int32)[None]]),
        jnp.concatenate([history.robot_modes[1:], jnp.asarray(robot_mode, jnp.int32)[None]]),
    )


def _dominant(modes, num_modes: int, preferred):
    """Most frequent mode in ``modes`` [K]; ties to the most recent; empty -> preferred."""
    k = modes.shape[0]
    hits = modes[None, :] == jnp.arange(num_modes)[:, None]  # [M, K]
    count = hits.sum(axis=1)
    last = jnp.max(jnp.where(hits, jnp.arange(k)[None, :], -1), axis=1)
    score = count * (k + 1) + last + 1
    return jnp.where(count.max() > 0, jnp.argmax(score), preferred).astype(jnp.int32)


def dominant_modes(history: History, num_modes: int, preferred_mode):
    """``(m_h, m_r)`` of a history (SPEC section 3)."""
    return (
        _dominant(history.human_modes, num_modes, preferred_mode),
        _dominant(history.robot_modes, num_modes, preferred_mode),
    )


class TaskTables(NamedTuple):
    """The task tables BAM needs, as JAX arrays (X states, R/H actions, M modes)."""

    human_mode_action: jax.Array  # [M, X]
    human_action_mode: jax.Array  # [X, H]
    robot_action_mode: jax.Array  # [X, R]


def task_tables(task) -> TaskTables:
    return TaskTables(
        jnp.asarray(task.human_mode_action, jnp.int32),
        jnp.asarray(task.human_action_mode, jnp.int32),
        jnp.asarray(task.robot_action_mode, jnp.int32),
    )


def mode_actions(tables: TaskTables, history: History, state, preferred_mode):
    """``(act(m_h), act(m_r))`` at ``state`` given the history: BAM's step features."""
    num_modes = tables.human_mode_action.shape[0]
    m_h, m_r = dominant_modes(history, num_modes, preferred_mode)
    return tables.human_mode_action[m_h, state], tables.human_mode_action[m_r, state]


def observe(tables: TaskTables, history: History, state, robot_action, human_action) -> History:
    """The history after a joint action at ``state``."""
    return push(history, tables.human_action_mode[state, human_action], tables.robot_action_mode[state, robot_action])


# --- features from logs ---------------------------------------------------------------


class Features(NamedTuple):
    """BAM's per-step features of logged sessions.

    Attributes:
      human_mode_action: int32 ``[S, T]`` act(m_h) at each step.
      robot_mode_action: int32 ``[S, T]`` act(m_r) at each step.
      human_action: int32 ``[S, T]`` the action taken.
      mask: bool ``[S, T]``.
      participant: int32 ``[S]``.
      num_actions: H (static).
      num_participants: P (static).
    """

    human_mode_action: jax.Array
    robot_mode_action: jax.Array
    human_action: jax.Array
    mask: jax.Array
    participant: jax.Array
    num_actions: int
    num_participants: int


@partial(jax.jit, static_argnames=("k",))
def _session_features(tables, state, robot_action, human_action, preferred, k):
    def one_session(state_t, robot_t, human_t, pref):
        def step(history, inputs):
            x, a_r, a_h = inputs
            feats = mode_actions(tables, history, x, pref)
            return observe(tables, history, x, a_r, a_h), feats

        _, (mh, mr) = jax.lax.scan(step, empty_history(k), (state_t, robot_t, human_t))
        return mh, mr

    return jax.vmap(one_session)(state, robot_action, human_action, preferred)


def features(sessions, task, k: int = 3, preferred_mode=None) -> Features:
    """BAM's step features from `Sessions`, vectorised over sessions.

    Args:
      sessions: `coadapt.logs.Sessions`.
      task: the `Task` the logs are of.
      k: history length.
      preferred_mode: mode index, or int ``[P]`` per participant; default the task's.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.logs import sessions_from_arrays
      >>> task = table_carrying()
      >>> s = sessions_from_arrays([[4, 4, 4]], [[0, 0, 0]], [[1, 1, 0]], [[True] * 3], [0], task)
      >>> f = features(s, task, k=1)
      >>> f.robot_mode_action.tolist()   # no history: the preferred mode (goal2 = ccw)
      [[1, 0, 0]]
    """
    task.require_modes("BAM")
    if preferred_mode is None:
        preferred_mode = task.preferred_mode
    preferred = np.broadcast_to(np.asarray(preferred_mode, np.int32), (sessions.num_participants,))
    preferred_s = jnp.asarray(preferred[sessions.participant])
    mh, mr = _session_features(
        task_tables(task),
        jnp.asarray(sessions.state),
        jnp.asarray(sessions.robot_action),
        jnp.asarray(sessions.human_action),
        preferred_s,
        k=int(k),
    )
    return Features(
        human_mode_action=mh,
        robot_mode_action=mr,
        human_action=jnp.asarray(sessions.human_action),
        mask=jnp.asarray(sessions.mask),
        participant=jnp.asarray(sessions.participant),
        num_actions=len(task.human_actions),
        num_participants=sessions.num_participants,
    )


# --- sufficient statistics ------------------------------------------------------------


def step_class(human_mode_action, robot_mode_action, human_action, num_actions: int):
    """Index of a step's class ``(act(m_h), act(m_r), a_h)`` in ``0..H**3-1``."""
    return (human_mode_action * num_actions + robot_mode_action) * num_actions + human_action


def class_counts(feats: Features) -> jax.Array:
    """float ``[P, C]``: how often each participant took each class of step.

    BAM's likelihood of a participant's steps depends on the steps only through these
    counts, so every model scores ``counts @ class_log_probs(alpha, eps, H)``.
    """
    h = feats.num_actions
    c = step_class(feats.human_mode_action, feats.robot_mode_action, feats.human_action, h)
    onehot = jax.nn.one_hot(c, h**3) * feats.mask[..., None]
    per_session = onehot.sum(axis=1)  # [S, C]
    return jax.ops.segment_sum(per_session, feats.participant, num_segments=feats.num_participants)


def class_log_probs(alpha, eps, num_actions: int):
    """``[..., C]`` log P(a_h | act(m_h), act(m_r)) for every step class, via `action_probs`."""
    h = num_actions
    grid = jnp.arange(h)
    mh, mr = jnp.meshgrid(grid, grid, indexing="ij")  # [H, H]
    alpha = jnp.asarray(alpha)[..., None, None]
    eps = jnp.asarray(eps)[..., None, None]
    probs = action_probs(alpha, eps, mh, mr, h)  # [..., H, H, H]
    return safe_log(probs.reshape(probs.shape[:-3] + (h**3,)))


def safe_log(p):
    """``log p`` with ``-inf`` where ``p = 0`` and a finite (zero) gradient there.

    ``jnp.log`` at 0 has an infinite derivative, and ``inf * 0`` in the backward pass turns
    every gradient through it into NaN even where the value is masked afterwards.

    Example:
      >>> import jax, jax.numpy as jnp
      >>> float(jax.grad(lambda a: safe_log(jnp.array([a, 0.0 * a])).clip(-9.0).sum())(0.5))   # jnp.log: nan
      2.0
    """
    positive = p > 0
    return jnp.where(positive, jnp.log(jnp.where(positive, p, 1.0)), -jnp.inf)


def log_likelihood_steps(alpha, eps, feats: Features) -> jax.Array:
    """float ``[S, T]`` log-likelihood of each logged step (0 on padding).

    Args:
      alpha: ``[P]`` adaptability per participant.
      eps: scalar or ``[P]`` noise.
    """
    alpha_s = jnp.asarray(alpha)[feats.participant][:, None]
    eps = jnp.asarray(eps)
    eps_s = eps[feats.participant][:, None] if eps.ndim else eps
    probs = action_probs(alpha_s, eps_s, feats.human_mode_action, feats.robot_mode_action, feats.num_actions)
    logp = safe_log(jnp.take_along_axis(probs, feats.human_action[..., None], axis=-1)[..., 0])
    return jnp.where(feats.mask, logp, 0.0)


# --- the online belief over an alpha grid (BAM paper Eq. 3) ---------------------------


@partial(jax.jit, static_argnames=("num_actions",))
def belief_update(log_belief, alpha_grid, eps, human_mode_action, robot_mode_action, human_action, num_actions: int):
    """One exact step of the robot's belief over an alpha grid (BAM paper Eq. 3).

    ``b'(alpha) ∝ b(alpha) P(a_h | alpha, eps, act(m_h), act(m_r))``, in log space.

    Args:
      log_belief: ``[Y]`` normalised log belief.
      alpha_grid: ``[Y]`` the grid values.
      eps: noise.
      human_mode_action, robot_mode_action: the step's features (ints).
      human_action: the action the human took.
      num_actions: H (static).

    Returns:
      ``[Y]`` the normalised log belief after the step: ``-inf`` everywhere (never NaN)
      when the action has probability zero under every grid value. Inside jit nothing
      can raise; `check_belief` turns that into an error outside.

    Example:
      >>> import jax.numpy as jnp
      >>> grid = jnp.array([0.0, 0.25, 0.5, 0.75, 1.0])
      >>> b = belief_update(jnp.log(jnp.full(5, 0.2)), grid, 0.05, 1, 0, 0, num_actions=2)
      >>> bool(jnp.argmax(b) == 4)    # the human switched to the robot's mode
      True
    """
    probs = action_probs(alpha_grid, eps, human_mode_action, robot_mode_action, num_actions)
    log_post = log_belief + jnp.log(probs[:, human_action])
    total = jax.scipy.special.logsumexp(log_post)
    return log_post - jnp.where(jnp.isfinite(total), total, 0.0)  # all -inf stays -inf (not -inf - -inf = NaN)


def check_belief(log_belief, where: str = "") -> None:
    """Raise if a belief became impossible (an action of probability zero under every value).

    Args:
      log_belief: ``[Y]`` a log belief from `belief_update`.
      where: the place to name in the message (participant, session, step).

    Raises:
      ImpossibleObservation: the belief is ``-inf`` (or NaN) everywhere.

    Example:
      >>> import jax.numpy as jnp
      >>> lb = belief_update(jnp.log(jnp.array([1.0, 0.0])), jnp.array([0.0, 1.0]), 0.0, 1, 0, 0, num_actions=2)
      >>> check_belief(lb, "session s1, step 3")
      Traceback (most recent call last):
      ...
      coadapt.errors.ImpossibleObservation: session s1, step 3: the human's action has probability zero under every alpha value (eps = 0?)
    """
    from coadapt.errors import ImpossibleObservation

    if not bool(jnp.all(jnp.isfinite(jnp.max(log_belief)))):
        raise ImpossibleObservation(f"{where}: the human's action has probability zero under every alpha value (eps = 0?)")


# --- BAM as a simulated person ----------------------------------------------------------


class Params(NamedTuple):
    """Per-participant BAM parameters (leading axis ``[P]``)."""

    alpha: jax.Array  # [P]
    eps: jax.Array  # [P]
    preferred_mode: jax.Array  # [P] int32

    @classmethod
    def create(cls, alpha, eps=0.05, preferred_mode=1) -> "Params":
        alpha = jnp.atleast_1d(jnp.asarray(alpha, jnp.float32))
        shape = alpha.shape
        return cls(
            alpha,
            jnp.broadcast_to(jnp.asarray(eps, jnp.float32), shape),
            jnp.broadcast_to(jnp.asarray(preferred_mode, jnp.int32), shape),
        )


def _policy_init(empty, params):
    return empty


def _policy_probs(tables, params, history, x):
    num_actions = tables.human_action_mode.shape[1]
    return action_probs(params.alpha, params.eps, *mode_actions(tables, history, x, params.preferred_mode), num_actions)


def _policy_update(tables, params, history, x, a_r, a_h):
    return observe(tables, history, x, a_r, a_h)


def human_policy(task, k: int = 3):
    """BAM as a `coadapt.tasks.HumanPolicy`: samples from `action_probs`.

    The functions are module-level, wrapped in `jax.tree_util.Partial` with the task's
    tables and an empty history (whose length is ``k``) as leaves: a freshly built policy
    of the same shapes does not recompile the simulator.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> person = human_policy(task, k=3)
      >>> p = person.probs(Params.create(alpha=[1.0], eps=0.0), person.init(None), 4)   # one participant
      >>> p[0].tolist()   # empty history: both modes are the preferred one (ccw)
      [0.0, 1.0]
    """
    from coadapt.tasks.simulate import HumanPolicy

    tables = task_tables(task)
    partial_ = jax.tree_util.Partial
    return HumanPolicy(
        init=partial_(_policy_init, empty_history(k)),
        probs=partial_(_policy_probs, tables),
        update=partial_(_policy_update, tables),
    )
