"""Reinforcement learning with human-assigned reward (Nikolaidis & Shah, HRI 2013, Sec. III-C): Sarsa(lambda).

The baseline of the cross-training study. The robot acts greedily on its action values
``Q(z, a)`` over the task's decision states (`coadapt.tasks.decisions`, the same states as
the cross-training mental model); after each robot action the person assigns a reward in
``{-r, 0, +r}``. Sarsa(lambda) with accumulating traces (Sutton & Barto 1998, Fig. 7.11)::

    delta_t = r_t + gamma_t Q(z_t, a_t) - Q(z_tm1, a_tm1)
    e(z_tm1, a_tm1) += 1
    Q <- Q + alpha delta_t e
    e <- gamma_t lambda e

``gamma_t`` is 0 when ``z_t`` is terminal (nothing follows the goal). The paper's
parameters: ``lambda = 0.9, gamma = 0.9, alpha = 0.3`` (`SarsaParams`' defaults).

`play_episodes` plays episodes of one or many robots with simulated people, given as two
tables: the person's next action and the rewards they assign (`Teacher`). With
``learn=False`` the values stay fixed, so the same kernel plays any fixed policy (a one-hot
``Q``): the cross-training forward and rotation phases and the task execution. The opening
of a human-first task (the robot's forced wait before the first placing) is played but
neither rewarded nor learned from.

Letters: Z decision states, R robot actions, H human actions, P robots (participants),
L steps per episode.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError
from coadapt.tasks.decisions import Decisions

NEGATIVE, NEUTRAL, POSITIVE = 0, 1, 2  # the feedback columns: -r, 0, +r


class SarsaParams(NamedTuple):
    """Sarsa(lambda)'s step size, discount and trace decay (paper Sec. IV-C)."""

    alpha: float = 0.3
    discount: float = 0.9
    lam: float = 0.9


class SarsaState(NamedTuple):
    """What the learner carries.

    Attributes:
      q: float32 ``[Z, R]`` (or ``[P, Z, R]``) action values.
      trace: float32 ``[Z, R]`` (or ``[P, Z, R]``) eligibility traces (0 at an episode's start).
    """

    q: jax.Array
    trace: jax.Array


class Teacher(NamedTuple):
    """A simulated person as tables (built by `coadapt.studies.trainers`).

    Attributes:
      human_probs: float ``[Z, R, H]`` (or ``[P, Z, R, H]``) the person's next action after
        robot action ``a`` in ``z``.
      feedback_probs: float ``[Z, R, 3]`` (or ``[P, Z, R, 3]``) the probability of assigning
        ``-r``, ``0``, ``+r`` to robot action ``a`` in ``z``.
    """

    human_probs: jax.Array
    feedback_probs: jax.Array


class Episodes(NamedTuple):
    """Played episodes, ``[P, L]`` each (the opening included as step 0 in a human-first task).

    Attributes:
      z: int32 decision state of each step.
      robot: int32 the robot's action.
      human_next: int32 the human's next action (the branch).
      reward: float32 the reward the person assigned (0 at the opening).
      mask: bool True on steps played (before the goal and the step limit).
    """

    z: jax.Array
    robot: jax.Array
    human_next: jax.Array
    reward: jax.Array
    mask: jax.Array


def initial_state(q) -> SarsaState:
    """A learner starting from action values ``q`` (``[Z, R]`` or ``[P, Z, R]``) with no traces.

    Example:
      >>> s = initial_state(np.zeros((3, 2)))
      >>> s.q.shape, float(s.trace.sum())
      ((3, 2), 0.0)
    """
    q = jnp.asarray(q, jnp.float32)
    if q.ndim not in (2, 3) or not bool(jnp.isfinite(q).all()):
        raise InputError(f"initial_state: q must be finite of shape [Z, R] or [P, Z, R], got shape {list(q.shape)}")
    return SarsaState(q=q, trace=jnp.zeros_like(q))


@jax.jit
def sarsa_lambda(state: SarsaState, z_tm1, a_tm1, r_t, discount_t, z_t, a_t, alpha, lam) -> SarsaState:
    """One Sarsa(lambda) update with accumulating traces (module docstring), unbatched.

    Args:
      state: `SarsaState` with ``q``, ``trace`` ``[Z, R]``.
      z_tm1, a_tm1: the state and action taken.
      r_t: the reward assigned to it.
      discount_t: ``gamma`` (0 when ``z_t`` is terminal).
      z_t, a_t: the next state and the action the policy takes there.
      alpha, lam: step size and trace decay.

    Returns:
      The updated `SarsaState`.

    Example:
      >>> s = initial_state(np.zeros((2, 2)))
      >>> s = sarsa_lambda(s, 0, 1, 1.0, 0.9, 1, 0, 0.3, 0.9)   # delta = 1
      >>> np.asarray(s.q, float).round(4).tolist(), np.asarray(s.trace, float).round(4).tolist()
      ([[0.0, 0.3], [0.0, 0.0]], [[0.0, 0.81], [0.0, 0.0]])
    """
    delta = r_t + discount_t * state.q[z_t, a_t] - state.q[z_tm1, a_tm1]
    trace = state.trace.at[z_tm1, a_tm1].add(1.0)
    return SarsaState(q=state.q + alpha * delta * trace, trace=discount_t * lam * trace)


def greedy(q, robot_valid) -> jax.Array:
    """int32 ``[..., Z]``: the greedy policy, the first valid action of largest value.

    Example:
      >>> greedy(np.array([[0.0, 2.0, 1.0]]), np.array([[True, False, True]])).tolist()
      [2]
    """
    return jnp.argmax(jnp.where(jnp.asarray(robot_valid), jnp.asarray(q), -jnp.inf), axis=-1).astype(jnp.int32)


def play_episodes(decisions: Decisions, state: SarsaState, teacher: Teacher, key, *, r: float = 1.0,
                  params: SarsaParams = SarsaParams(), learn: bool = True, max_steps: int = 20):
    """Play one episode per robot, greedy on ``state.q``, learning by Sarsa(lambda) when ``learn`` (jitted, vmapped).

    Each robot ``p`` plays with its person ``p``: in ``z`` it takes ``a = argmax_valid Q(z, .)``,
    the person's next action ``h ~ human_probs[z, a]`` gives ``z' = successor[z, a, h]``, the
    person assigns ``{-r, 0, +r}`` from ``feedback_probs[z, a]``; then Sarsa(lambda) updates
    with the greedy ``a' `` at ``z'``. Traces start at 0.

    Args:
      decisions: the task's `Decisions`.
      state: `SarsaState` with ``q`` ``[P, Z, R]`` (traces are reset).
      teacher: `Teacher` with ``[P, ...]`` tables.
      key: PRNG key.
      r: the reward magnitude.
      params: `SarsaParams`.
      learn: update the values (Sarsa) or play them fixed.
      max_steps: the most task steps (the opening not counted).

    Returns:
      ``(state, episodes)``: the `SarsaState` after the episodes, and `Episodes` ``[P, L]``.

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> cw = np.zeros((1, 11, 2, 2)); cw[..., 0] = 1.0                      # the person pushes cw
      >>> praise_cw = np.zeros((1, 11, 2, 3)); praise_cw[:, :, 0, 2] = 1; praise_cw[:, :, 1, 0] = 1
      >>> q0 = np.zeros((1, 11, 2)); q0[..., 1] = 1.0                          # the robot starts ccw
      >>> s, ep = play_episodes(d, initial_state(q0), Teacher(cw, praise_cw), jax.random.PRNGKey(0), max_steps=30)
      >>> int(ep.mask.sum()) > 6, greedy(s.q, d.robot_valid)[0, 4].tolist()   # it learned cw where it was
      (True, 0)
    """
    num_z, num_r, num_h = np.shape(decisions.successor)
    q = jnp.asarray(state.q, jnp.float32)
    human_probs = jnp.asarray(teacher.human_probs, jnp.float32)
    feedback = jnp.asarray(teacher.feedback_probs, jnp.float32)
    num_p = q.shape[0] if q.ndim == 3 else -1
    if q.shape != (num_p, num_z, num_r) or human_probs.shape != (num_p, num_z, num_r, num_h) or \
            feedback.shape != (num_p, num_z, num_r, 3):
        raise InputError(f"play_episodes: q [P, {num_z}, {num_r}], human_probs [P, {num_z}, {num_r}, {num_h}] and "
                         f"feedback_probs [P, {num_z}, {num_r}, 3] expected, got {list(q.shape)}, "
                         f"{list(human_probs.shape)} and {list(feedback.shape)}")
    if not (np.isfinite(float(r)) and int(max_steps) >= 1 and 0 <= params.discount <= 1 and 0 <= params.lam <= 1
            and params.alpha > 0):
        raise InputError(f"play_episodes: r finite, max_steps >= 1, discount and lam in [0, 1], alpha > 0 expected, "
                         f"got r={r}, max_steps={max_steps}, {params}")
    opening = np.asarray(decisions.state) < 0
    tables = (jnp.asarray(decisions.successor, jnp.int32), jnp.asarray(decisions.robot_valid),
              jnp.asarray(decisions.terminal), jnp.asarray(opening), jnp.int32(decisions.start))
    scalars = jnp.asarray([r, params.alpha, params.discount, params.lam, float(bool(learn))], jnp.float32)
    return _play(tables, q, human_probs, feedback, key, scalars, num_scan=int(max_steps) + int(opening.any()))


@partial(jax.jit, static_argnames=("num_scan",))
def _play(tables, q, human_probs, feedback, key, scalars, num_scan: int):
    # learning is a traced flag, not a static one: one program plays and learns
    successor, robot_valid, terminal, opening, start = tables
    r, alpha, gamma, lam, learn = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4] > 0
    keys = jax.random.split(key, q.shape[0])
    signs = jnp.asarray([-1.0, 0.0, 1.0], jnp.float32)

    def episode(q, human_probs, feedback, key):
        u = jax.random.uniform(key, (num_scan, 2))
        h_cdf, f_cdf = jnp.cumsum(human_probs, axis=-1), jnp.cumsum(feedback, axis=-1)

        def act(q, z):
            return jnp.argmax(jnp.where(robot_valid[z], q[z], -jnp.inf)).astype(jnp.int32)

        def step(carry, u_t):
            state, z, a, live = carry
            h = jnp.minimum(jnp.sum(h_cdf[z, a] <= u_t[0] * h_cdf[z, a, -1]), human_probs.shape[-1] - 1)
            f = jnp.minimum(jnp.sum(f_cdf[z, a] <= u_t[1] * f_cdf[z, a, -1]), 2)
            reward = jnp.where(opening[z], 0.0, r * signs[f])
            z_next = successor[z, a, h]
            a_next = act(state.q, z_next)
            discount = jnp.where(terminal[z_next], 0.0, gamma)
            new = sarsa_lambda(state, z, a, reward, discount, z_next, a_next, alpha, lam)
            update = learn & live & ~opening[z]
            state = jax.tree_util.tree_map(lambda n, o: jnp.where(update, n, o), new, state)
            out = (z, a, h, jnp.where(live, reward, 0.0), live)
            live_next = live & ~terminal[z_next]
            return (state, jnp.where(live, z_next, z), jnp.where(live, a_next, a), live_next), out

        state0 = SarsaState(q=q, trace=jnp.zeros_like(q))
        carry0 = (state0, start, act(q, start), ~terminal[start])
        (state, _, _, _), out = jax.lax.scan(step, carry0, u)
        return state, out

    states, (z, a, h, reward, mask) = jax.vmap(episode)(q, human_probs, feedback, keys)
    return states, Episodes(z=z, robot=a, human_next=h, reward=reward, mask=mask)


play_episodes.jitted = _play
