"""Simulated people who train a robot on place-and-drill (cross-training paper Sec. IV; thesis Sec. 4.4).

A trainer has a preferred strategy, a type and an order of the holes
(`coadapt.tasks.drill`: ``efficient``, each screw drilled as soon as it is placed;
``safe``, all screws placed before any is drilled), e.g. "drill each screw as soon as I
place it, left to right" is ``efficient`` with order A, B, C. From it follow, at every
decision state (`coadapt.tasks.decisions`):

* **their placing** in each world state, the first empty hole in their order
  (`drill.demonstrated_action`); with probability ``slip`` another valid placing instead;
* **their preferred robot action** after any human action, the type's reply to it (the
  same function): what they show in the cross-training rotation phase, what they annotate
  for the mental-model similarity, and what they judge the robot by when assigning rewards;
* **their rewards** in the Sarsa(lambda) condition: ``+r`` for the preferred robot action,
  ``-r`` otherwise, with the two failure modes the thesis describes (Sec. 4.4.2), each a
  per-step probability:

  - ``neutral``: overly neutral rewards: 0 instead of ``+r`` or ``-r`` ("a tendency toward more
    neutral reward values, even when the actions performed by the robot were very
    different from their stated preferences");
  - ``future``: rewards meant for the future: ``+r`` for a valid drill that is not their
    preferred action ("the participant then assigned a positive reward to the robot,
    assuming that this would encourage the robot drilling behavior"). Our reading: the
    reward encourages the kind of action they want to see more of, not the action in its
    state.

* **a change of strategy**: from round ``change_round`` on (0-based; -1: never) they follow
  ``new_kind`` and ``new_order`` (thesis Sec. 4.4.1: a participant who "changed the sequence
  from B-A-C to A-C-B during the third round").

Letters: P trainers, X world states, Z decision states, R robot actions, H human actions.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError
from coadapt.robots.reward_assignment import NEGATIVE, NEUTRAL, POSITIVE
from coadapt.logs import sessions_from_arrays
from coadapt.tasks import decision_steps
from coadapt.tasks.drill import STATUS, WAIT, demonstrated_action

PERMUTATIONS = np.asarray(list(itertools.permutations(range(3))), np.int32)  # [6, 3]


class Trainer(NamedTuple):
    """``P`` simulated trainers (module docstring).

    Attributes:
      kind: int ``[P]`` 0 efficient, 1 safe.
      order: int ``[P, 3]`` the holes (0 = A) in their order.
      new_kind: int ``[P]`` the type after a change of strategy.
      new_order: int ``[P, 3]`` the order after it.
      change_round: int ``[P]`` the first round of the new strategy (-1: never changes).
      neutral: float ``[P]`` per-step probability of an overly neutral reward.
      future: float ``[P]`` per-step probability of a reward meant for the future.
      slip: float ``[P]`` per-step probability of placing another hole than preferred.
    """

    kind: np.ndarray
    order: np.ndarray
    new_kind: np.ndarray
    new_order: np.ndarray
    change_round: np.ndarray
    neutral: np.ndarray
    future: np.ndarray
    slip: np.ndarray


def make_trainers(kind, order, *, neutral=0.0, future=0.0, slip=0.0, new_kind=None, new_order=None,
                  change_round=-1) -> Trainer:
    """`Trainer` from arrays (scalars broadcast over the ``P`` trainers), checked.

    Example:
      >>> t = make_trainers([0, 1], [[0, 1, 2], [2, 1, 0]], neutral=0.2)
      >>> t.neutral.tolist(), t.change_round.tolist()
      ([0.2, 0.2], [-1, -1])
    """
    kind = np.asarray(kind, np.int32).reshape(-1)
    num = len(kind)
    order = np.asarray(order, np.int32)
    new_kind = kind.copy() if new_kind is None else np.broadcast_to(np.asarray(new_kind, np.int32), (num,)).copy()
    new_order = order.copy() if new_order is None else np.asarray(new_order, np.int32)
    for name, value in (("order", order), ("new_order", new_order)):
        if value.shape != (num, 3) or not (np.sort(value, axis=1) == np.arange(3)).all():
            raise InputError(f"make_trainers: {name} must be permutations of (0, 1, 2) of shape [{num}, 3], got shape {list(value.shape)}")
    if not np.isin(kind, (0, 1)).all() or not np.isin(new_kind, (0, 1)).all():
        raise InputError("make_trainers: kind and new_kind must be 0 (efficient) or 1 (safe)")
    probs = {}
    for name, value in (("neutral", neutral), ("future", future), ("slip", slip)):
        v = np.broadcast_to(np.asarray(value, np.float64), (num,)).copy()
        if not (np.isfinite(v).all() and (v >= 0).all() and (v <= 1).all()):
            raise InputError(f"make_trainers: {name} must be probabilities in [0, 1], got {v.tolist()}")
        probs[name] = v
    if probs["neutral"].max(initial=0) + probs["future"].max(initial=0) > 1:
        raise InputError("make_trainers: neutral + future must not exceed 1")
    change = np.broadcast_to(np.asarray(change_round, np.int64), (num,)).astype(np.int32)
    if (change < -1).any():
        raise InputError(f"make_trainers: change_round must be -1 (never) or a round >= 0, got {change.tolist()}")
    return Trainer(kind, order, new_kind, new_order, change, probs["neutral"], probs["future"], probs["slip"])


def draw_trainers(rng: np.random.Generator, num: int, *, neutral=0.0, future=0.0, slip=0.0, change_round=-1,
                  balanced: bool = True) -> Trainer:
    """``num`` trainers of random order; with ``change_round >= 0`` each changes to another order then.

    Args:
      rng: a NumPy generator.
      num: ``P``.
      neutral, future, slip, change_round: as in `make_trainers`.
      balanced: half of each type (in random positions; the odd one out drawn), so that
        groups compared between subjects differ by their training, not by their mix of
        types; else each type with probability 1/2.

    Example:
      >>> t = draw_trainers(np.random.default_rng(0), 4, change_round=2)
      >>> t.order.shape, int(t.kind.sum()), bool((t.order != t.new_order).any(axis=1).all())
      ((4, 3), 2, True)
    """
    if int(num) < 1:
        raise InputError(f"draw_trainers: num must be at least 1, got {num}")
    if balanced:
        kind = rng.permutation(np.concatenate([np.arange(num - num % 2) % 2, rng.integers(0, 2, num % 2)]))
    else:
        kind = rng.integers(0, 2, num)
    first = rng.integers(0, 6, num)
    other = (first + rng.integers(1, 6, num)) % 6  # any order but the first
    return make_trainers(kind, PERMUTATIONS[first], neutral=neutral, future=future, slip=slip,
                         new_order=PERMUTATIONS[other], change_round=change_round)


def strategy(trainers: Trainer, round_index: int) -> tuple[np.ndarray, np.ndarray]:
    """``(kind [P], order [P, 3])``: each trainer's strategy in round ``round_index`` (0-based).

    Example:
      >>> t = make_trainers([0], [[0, 1, 2]], new_order=[[2, 1, 0]], change_round=1)
      >>> strategy(t, 0)[1].tolist(), strategy(t, 1)[1].tolist()
      ([[0, 1, 2]], [[2, 1, 0]])
    """
    changed = (trainers.change_round >= 0) & (int(round_index) >= trainers.change_round)
    return np.where(changed, trainers.new_kind, trainers.kind), np.where(changed[:, None], trainers.new_order, trainers.order)


def preferences(decisions, kind, order) -> tuple[np.ndarray, np.ndarray]:
    """``(placing [P, X], robot [P, Z])``: each trainer's placing per world state and preferred robot action per decision state.

    At the opening the robot's one valid action (it waits for the first placing).

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("place-and-drill"))
      >>> placing, robot = preferences(d, [0, 1], [[0, 1, 2], [0, 1, 2]])
      >>> z = d.labels.index("EEE|place_A")
      >>> placing[:, 0].tolist(), robot[:, z].tolist()   # both place A first; efficient drills it, safe waits
      ([0, 0], [0, 3])
    """
    x = np.clip(np.asarray(decisions.state), 0, None)
    h = np.where(np.asarray(decisions.human) < 0, WAIT, np.asarray(decisions.human))
    placing, robot = _preferences(jnp.asarray(kind, jnp.int32).reshape(-1), jnp.asarray(order, jnp.int32).reshape(-1, 3),
                                  jnp.asarray(STATUS), jnp.asarray(STATUS[x]), jnp.asarray(h, jnp.int32))
    robot = np.where(np.asarray(decisions.state) < 0, decisions.opening_action, np.asarray(robot))
    return np.asarray(placing, np.int64), robot.astype(np.int64)


@jax.jit
def _preferences(kind, order, status, status_z, human_z):
    def one(k, o):
        placing = jax.vmap(lambda s: demonstrated_action(s, k, o)[0])(status)
        robot = jax.vmap(lambda s, hz: demonstrated_action(s, k, o, human=hz)[1])(status_z, human_z)
        return placing, robot

    return jax.vmap(one)(kind, order)


def human_probs(decisions, placing, slip) -> np.ndarray:
    """float64 ``[P, Z, R, H]``: the trainers' next action after each robot action (``slip``: another valid placing).

    The next action is taken on the world state after the step; where their placing is
    not valid there (a branch into the goal), the first valid action.

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("place-and-drill"))
      >>> placing, _ = preferences(d, [0], [[2, 1, 0]])
      >>> human_probs(d, placing, [0.3])[0, d.start, 3].round(2).tolist()   # C first, else A or B
      [0.15, 0.15, 0.7, 0.0]
    """
    placing = np.asarray(placing, np.int64)
    slip = np.asarray(slip, np.float64).reshape(-1, 1, 1, 1)
    valid = np.asarray(decisions.human_valid, bool)  # [Z, R, H]
    num_h = valid.shape[-1]
    after = np.asarray(decisions.state)[np.asarray(decisions.successor)[:, :, 0]]  # [Z, R] the holes after the step
    chosen = np.eye(num_h, dtype=bool)[placing[:, after]] & valid  # [P, Z, R, H]
    first = np.eye(num_h, dtype=bool)[np.argmax(valid, axis=-1)]
    chosen = np.where(chosen.any(axis=-1, keepdims=True), chosen, first)
    others = valid & ~chosen & (np.arange(num_h) != WAIT)
    others_n = others.sum(axis=-1, keepdims=True)
    spread = np.where(others_n > 0, others / np.maximum(others_n, 1), 0.0)
    slip = np.where(others_n > 0, slip, 0.0)
    return (1.0 - slip) * chosen + slip * spread


def feedback_probs(decisions, robot, neutral, future) -> np.ndarray:
    """float64 ``[P, Z, R, 3]``: the probability of assigning ``-r, 0, +r`` to each robot action (module docstring).

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("place-and-drill"))
      >>> _, robot = preferences(d, [0], [[0, 1, 2]])
      >>> f = feedback_probs(d, robot, [0.2], [0.5])
      >>> z = d.labels.index("PPP|wait")   # the preferred drill_A; drill_B is a drill too, wait is not
      >>> f[0, z].round(2).tolist()
      [[0.0, 0.2, 0.8], [0.3, 0.2, 0.5], [0.3, 0.2, 0.5], [0.8, 0.2, 0.0]]
    """
    robot = np.asarray(robot, np.int64)
    neutral = np.asarray(neutral, np.float64).reshape(-1, 1, 1)
    future = np.asarray(future, np.float64).reshape(-1, 1, 1)
    num_r = np.shape(decisions.robot_valid)[1]
    right = robot[:, :, None] == np.arange(num_r)  # [P, Z, R]
    drill = np.asarray(decisions.robot_valid, bool) & (np.arange(num_r) != WAIT)  # [Z, R]
    encouraged = ~right & drill
    out = np.zeros(right.shape + (3,))
    out[..., NEUTRAL] = neutral
    out[..., POSITIVE] = np.where(right, 1.0 - neutral, np.where(encouraged, future, 0.0))
    out[..., NEGATIVE] = 1.0 - out[..., NEUTRAL] - out[..., POSITIVE]
    return out


def annotations(task, decisions, kind, order):
    """`coadapt.logs.Sessions`: each trainer's annotated preferred sequence to task completion, one session each.

    Their placing and their preferred robot action, step by step from ``EEE`` (what
    `coadapt.tasks.simulate_demonstrations` draws without deviations).

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> task = get_task("place-and-drill")
      >>> notes = annotations(task, decisions(task), [1], [[0, 1, 2]])
      >>> [task.robot_actions[a] for a in notes.robot_action[0]]
      ['wait', 'wait', 'wait', 'drill_A', 'drill_B', 'drill_C']
    """
    placing, robot = preferences(decisions, kind, order)
    num_p, num_h = len(placing), np.shape(decisions.successor)[2]
    steps = 2 * len(STATUS[0])  # the longest plan, safe: place all, then drill all
    x = np.full((num_p, steps), int(task.start_state))
    h, a, mask = (np.zeros((num_p, steps), np.int64) for _ in range(3))
    mask = mask.astype(bool)
    terminal = np.asarray(task.terminal, bool)
    for p in range(num_p):
        state = int(task.start_state)
        for t in range(steps):
            if terminal[state]:
                break
            x[p, t], h[p, t], mask[p, t] = state, placing[p, state], True
            a[p, t] = robot[p, state * num_h + h[p, t]]
            state = int(task.next_state[state, a[p, t], h[p, t]])
    width = int(mask.sum(axis=1).max())
    return sessions_from_arrays(x[:, :width] * mask[:, :width], a[:, :width], h[:, :width], mask[:, :width],
                                np.arange(num_p), task)


def sequence_states(decisions, sessions) -> np.ndarray:
    """bool ``[S, Z]``: the decision states on each annotated sequence (the opening included), for the entropy rate.

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> task = get_task("place-and-drill")
      >>> d = decisions(task)
      >>> keep = sequence_states(d, annotations(task, d, [0], [[0, 1, 2]]))
      >>> [d.labels[z] for z in np.flatnonzero(keep[0])]
      ['EEE|place_A', 'DEE|place_B', 'DDE|place_C', 'begin']
    """
    z, _, _, mask = decision_steps(decisions, sessions)
    out = np.zeros((len(z), decisions.num_states), bool)
    rows = np.repeat(np.arange(len(z)), z.shape[1])
    out[rows[mask.reshape(-1)], z.reshape(-1)[mask.reshape(-1)]] = True
    return out
