"""The place-and-drill task (cross-training paper, Sec. IV-B; SPEC section 4) and its demonstrations.

Three holes ``A``, ``B``, ``C``, each ``E`` (empty), ``P`` (a screw placed) or ``D``
(drilled). A state's label is the three letters for A, B, C (``"PEE"``: a screw in A);
its index is the base-3 number with ``E, P, D = 0, 1, 2`` (``EEE`` = 0, ``DDD`` = 26).
Sessions start at ``EEE``; ``DDD`` is the goal, absorbing.

The human places (``place_A``, ``place_B``, ``place_C``, ``wait``), the robot drills
(``drill_A``, ``drill_B``, ``drill_C``, ``wait``). In one step the human acts first, then
the robot, so the robot may drill the screw placed in the same step. Placing on a hole
that is not empty, or drilling a hole that is not placed after the human's action, is
invalid: such logs are refused (`Task.valid`), and in planning the action has no effect
and costs ``invalid_cost``.

The joint sequence of a session (used to cluster demonstrations) interleaves the two
agents in the order they act: ``h_0, r_0, h_1, r_1, ..., h_{T-1}, r_{T-1}``, where at
step ``t`` the human's ``h_t`` acts on ``x_t`` (the logged ``state``), the robot's ``r_t``
on ``x_t`` after ``h_t``, and ``x_{t+1} = next_state[x_t, r_t, h_t]``. `joint_sequence`
builds it from `Sessions`.

Rewards (a choice; SPEC leaves it open): each step before the goal costs ``step_cost``
(1), each invalid action ``invalid_cost`` (1) more, the step that reaches ``DDD`` earns
``goal_reward`` (0), and nothing happens in ``DDD``; discount 0.95. The efficient plan
(3 steps) is then worth ``-(1 + 0.95 + 0.95**2)``, the safe one (6 steps) less.

The BAM modes do not apply: ``modes = ()``, the mode tables are ``[0, X]``,
``preferred_mode = -1`` and `Task.human_action_mode` is all -1.

Demonstration types (`simulate_demonstrations`), each for an order ``o`` of the holes:

* ``efficient`` (0): the human places the first empty hole in ``o`` and the robot drills,
  in the same step, the first placed hole in ``o``: ``place o_t, drill o_t`` for t = 0, 1, 2.
* ``safe`` (1): the human places the first empty hole in ``o``; the robot waits while a
  hole was empty at the start of the step, then drills the placed holes in the order ``o``
  (the human waiting): three placing steps, then three drilling steps.

Both are policies of the state, so after a deviation the demonstrator carries on from
where the deviation left the holes.
"""

from __future__ import annotations

import itertools
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.logs.sessions import Sessions, sessions_from_arrays
from coadapt.tasks.base import Task, register_task

HOLES = ("A", "B", "C")
EMPTY, PLACED, DRILLED = 0, 1, 2
LETTERS = "EPD"
WAIT = 3  # the index of ``wait`` for both agents
HUMAN_ACTIONS = ("place_A", "place_B", "place_C", "wait")
ROBOT_ACTIONS = ("drill_A", "drill_B", "drill_C", "wait")
EFFICIENT, SAFE = 0, 1
TYPES = ("efficient", "safe")
STATE_LABELS = tuple("".join(letters) for letters in itertools.product(LETTERS, repeat=3))
STATUS = np.array([[LETTERS.index(c) for c in label] for label in STATE_LABELS], dtype=np.int32)  # [X, 3]
START, GOAL = STATE_LABELS.index("EEE"), STATE_LABELS.index("DDD")


def apply_joint(status, robot_action: int, human_action: int):
    """One step on the holes: ``(new status, human's action valid, robot's action valid)``.

    Args:
      status: the three holes' statuses (``EMPTY``, ``PLACED`` or ``DRILLED``).
      robot_action, human_action: action indices (``WAIT`` = 3).

    Example:
      >>> apply_joint([0, 0, 0], 0, 0)   # place A, then drill it in the same step
      ([2, 0, 0], True, True)
      >>> apply_joint([0, 0, 0], 1, 0)   # drilling B, which is empty: no effect
      ([1, 0, 0], True, False)
    """
    holes = [int(s) for s in status]
    human_ok = human_action == WAIT or holes[human_action] == EMPTY
    if human_action != WAIT and human_ok:
        holes[human_action] = PLACED
    robot_ok = robot_action == WAIT or holes[robot_action] == PLACED
    if robot_action != WAIT and robot_ok:
        holes[robot_action] = DRILLED
    return holes, bool(human_ok), bool(robot_ok)


def state_index(status) -> int:
    """The state index of three hole statuses (base 3, hole A first).

    Example:
      >>> state_index([1, 0, 0]), STATE_LABELS[state_index([1, 0, 0])]
      (9, 'PEE')
    """
    a, b, c = (int(s) for s in status)
    return 9 * a + 3 * b + c


def _tables(step_cost: float, invalid_cost: float, goal_reward: float):
    """``(next_state, reward, valid)``, each ``[X, R, H]``."""
    shape = (len(STATE_LABELS), len(ROBOT_ACTIONS), len(HUMAN_ACTIONS))
    next_state = np.empty(shape, dtype=np.int32)
    reward = np.zeros(shape)
    valid = np.empty(shape, dtype=bool)
    for x, r, h in itertools.product(*(range(n) for n in shape)):
        holes, human_ok, robot_ok = apply_joint(STATUS[x], r, h)
        valid[x, r, h] = human_ok and robot_ok
        if x == GOAL:  # absorbing: no move, no reward
            next_state[x, r, h] = GOAL
            continue
        next_state[x, r, h] = state_index(holes)
        misses = (not human_ok) + (not robot_ok)
        reward[x, r, h] = -step_cost - invalid_cost * misses + goal_reward * (next_state[x, r, h] == GOAL)
    return next_state, reward, valid


def place_and_drill(
    step_cost: float = 1.0,
    invalid_cost: float = 1.0,
    goal_reward: float = 0.0,
    discount: float = 0.95,
    max_steps: int = 20,
) -> Task:
    """Build the place-and-drill task (see the module docstring for the rules and rewards).

    Args:
      step_cost: cost of each step before the goal.
      invalid_cost: extra cost of each invalid action (human's or robot's).
      goal_reward: reward of the step that reaches ``DDD``.
      discount: discount factor for planning.
      max_steps: step limit of a simulated session.

    Example:
      >>> task = place_and_drill()
      >>> x, h, r = task.state_labels.index("EEE"), HUMAN_ACTIONS.index("place_A"), ROBOT_ACTIONS.index("drill_A")
      >>> task.state_labels[task.next_state[x, r, h]], float(task.reward[x, r, h]), bool(task.valid[x, r, h])
      ('DEE', -1.0, True)
      >>> r = ROBOT_ACTIONS.index("drill_B")   # B is empty: no effect, and a cost
      >>> task.state_labels[task.next_state[x, r, h]], float(task.reward[x, r, h]), bool(task.valid[x, r, h])
      ('PEE', -2.0, False)
    """
    next_state, reward, valid = _tables(float(step_cost), float(invalid_cost), float(goal_reward))
    terminal = np.zeros(len(STATE_LABELS), dtype=bool)
    terminal[GOAL] = True
    no_modes = np.zeros((0, len(STATE_LABELS)), dtype=np.int32)
    return Task(
        name="place-and-drill",
        state_labels=STATE_LABELS,
        robot_actions=ROBOT_ACTIONS,
        human_actions=HUMAN_ACTIONS,
        modes=(),
        next_state=next_state,
        reward=reward,
        terminal=terminal,
        human_mode_action=no_modes,
        robot_mode_action=no_modes.copy(),
        start_state=START,
        preferred_mode=-1,
        discount=float(discount),
        max_steps=int(max_steps),
        goals=(("done", GOAL),),
        valid=valid,
        human_first=True,
    )


register_task("place-and-drill", place_and_drill)


# ------------------------------------------------------------------ demonstrations


class Demonstrations(NamedTuple):
    """What `simulate_demonstrations` drew, one row per session (the sessions' order).

    Session ``s`` is demonstration ``s % D`` of participant ``s // D``.

    Attributes:
      type: int ``[P]`` each participant's type (0 efficient, 1 safe).
      order: int ``[S, 3]`` the holes (0 = A) in the order the session demonstrates.
      deviated: bool ``[S, T]`` True on the steps whose joint action was replaced.
      final_state: int ``[S]`` the state the session ended in (``DDD`` unless cut off).
    """

    type: np.ndarray
    order: np.ndarray
    deviated: np.ndarray
    final_state: np.ndarray


def demonstrated_action(status, kind, order, human=None):
    """The joint action ``(human, robot)`` that type ``kind`` takes on hole statuses ``status``.

    Args:
      status: int ``[3]`` the holes' statuses.
      kind: ``EFFICIENT`` or ``SAFE``.
      order: int ``[3]`` the holes in the demonstration's order.
      human: optional: the human's action already taken (any, valid or not); the robot's
        action is then the type's reply to it (the cross-training trainers ask this at
        every decision state). Default: the type's own placing.

    Example:
      >>> [int(a) for a in demonstrated_action(jnp.array([0, 0, 0]), EFFICIENT, jnp.array([2, 0, 1]))]
      [2, 2]
      >>> [int(a) for a in demonstrated_action(jnp.array([1, 1, 0]), SAFE, jnp.array([0, 1, 2]))]
      [2, 3]
      >>> [int(a) for a in demonstrated_action(jnp.array([2, 0, 0]), EFFICIENT, jnp.array([0, 1, 2]), human=2)]
      [2, 2]
    """
    status, order = jnp.asarray(status), jnp.asarray(order)
    empty = status[order] == EMPTY
    own = jnp.where(empty.any(), order[jnp.argmax(empty)], WAIT)
    human = own if human is None else jnp.asarray(human)
    placing = (jnp.arange(3) == human) & (status == EMPTY)  # an invalid placing changes nothing
    after = jnp.where(placing, PLACED, status)
    placed = after[order] == PLACED
    may_drill = (kind == EFFICIENT) | ~(status == EMPTY).any()
    robot = jnp.where(placed.any() & may_drill, order[jnp.argmax(placed)], WAIT)
    return human, robot


def _other_valid(valid_x, human, robot, u):
    """The valid joint action ``(human, robot)`` other than the given one at uniform ``u`` in [0, 1)."""
    num_h = valid_x.shape[1]
    allowed = valid_x.at[robot, human].set(False).reshape(-1)
    count = jnp.cumsum(allowed)
    pick = jnp.argmax(count > jnp.floor(u * count[-1]))  # the (floor(u * n) + 1)-th allowed one
    return pick % num_h, pick // num_h


def _session(tables, kind, order, uniforms, deviation):
    """One session; ``uniforms [T, 2]``: per step, whether to deviate and to which joint action."""
    next_state, valid, terminal, status, start = tables

    def step(x, u):
        live = ~terminal[x]
        human, robot = demonstrated_action(status[x], kind, order)
        deviate = live & (u[0] < deviation)
        other_h, other_r = _other_valid(valid[x], human, robot, u[1])
        human, robot = jnp.where(deviate, other_h, human), jnp.where(deviate, other_r, robot)
        x_next = jnp.where(live, next_state[x, robot, human], x)
        return x_next, (x, robot, human, live, deviate)

    x_end, steps = jax.lax.scan(step, jnp.asarray(start, jnp.int32), uniforms)
    return (*steps, x_end)


@partial(jax.jit, static_argnames=("num_d", "order", "max_steps"))
def _demonstrate(tables, kinds, given, key, deviation, num_d: int, order: str, max_steps: int):
    """All ``P * D`` sessions in one program: orders drawn, then vmapped over sessions, scanned over steps."""
    key_order, key_steps = jax.random.split(key)
    orders = given if order == "given" else _draw_orders(key_order, kinds.shape[0], num_d, order)
    uniforms = jax.random.uniform(key_steps, (orders.shape[0], max_steps, 2))
    out = jax.vmap(_session, in_axes=(None, 0, 0, 0, None))(tables, jnp.repeat(kinds, num_d), orders, uniforms, deviation)
    return orders, out


def _draw_orders(key, num_p: int, num_d: int, order: str):
    """int ``[P * D, 3]``: a uniformly random order of the holes per session or per participant."""
    perms = jnp.asarray(list(itertools.permutations(range(3))), jnp.int32)
    if order == "random":
        return perms[jax.random.randint(key, (num_p * num_d,), 0, len(perms))]
    return jnp.repeat(perms[jax.random.randint(key, (num_p,), 0, len(perms))], num_d, axis=0)


def _type_indices(types) -> np.ndarray:
    """``types`` as int ``[P]``: 0/1 or the names ``"efficient"`` / ``"safe"``."""
    values = np.asarray(types).reshape(-1)
    if values.dtype.kind in "US":
        unknown = sorted(set(values.tolist()) - set(TYPES))
        if unknown:
            raise ValueError(f"unknown demonstration type(s) {unknown} (expected one of: {', '.join(TYPES)})")
        return np.array([TYPES.index(v) for v in values.tolist()], dtype=np.int32)
    if values.size and (values.dtype.kind not in "iu" or values.min() < 0 or values.max() > 1):
        raise ValueError(f"types must be 0 (efficient) or 1 (safe), got {np.unique(values).tolist()}")
    return values.astype(np.int32)


def _given_orders(order, num_p: int, num_d: int):
    """``(mode, orders)``: ``order`` checked; orders int ``[P * D, 3]`` when given, else None."""
    if isinstance(order, str):
        if order in ("random", "per-participant"):
            return order, None
        raise ValueError(f"order {order!r}: expected 'random', 'per-participant' or an int array [P, 3] or [P, D, 3]")
    given = np.asarray(order)
    if given.shape == (num_p, 3):
        given = np.repeat(given[:, None], num_d, axis=1)
    if given.shape != (num_p, num_d, 3) or not np.array_equal(np.sort(given, axis=-1), np.broadcast_to([0, 1, 2], given.shape)):
        raise ValueError(f"order: expected permutations of (0, 1, 2) of shape [{num_p}, 3] or [{num_p}, {num_d}, 3], got shape {given.shape}")
    return "given", jnp.asarray(given.reshape(num_p * num_d, 3), jnp.int32)


def _check_options(num_demonstrations, deviation, max_steps) -> None:
    if int(num_demonstrations) < 1:
        raise ValueError(f"num_demonstrations {num_demonstrations}: must be at least 1")
    if not 0.0 <= float(deviation) <= 1.0:
        raise ValueError(f"deviation {deviation}: must lie in [0, 1]")
    if int(max_steps) < 1:
        raise ValueError(f"max_steps {max_steps}: must be at least 1")


def simulate_demonstrations(
    task: Task,
    types,
    key,
    num_demonstrations: int = 3,
    deviation: float = 0.05,
    order="random",
    max_steps: int | None = None,
) -> tuple[Sessions, Demonstrations]:
    """Simulate demonstrations of the two study types (module docstring), vectorised.

    At each step, with probability ``deviation`` the demonstrated joint action is replaced
    by a uniformly random *valid* joint action other than it, so the logs stay valid.

    Args:
      task: the `place_and_drill` task.
      types: ``[P]`` each participant's type: 0 / ``"efficient"`` or 1 / ``"safe"``.
      key: PRNG key.
      num_demonstrations: sessions per participant (``D``).
      deviation: per-step probability of a deviation.
      order: ``"random"`` (a new order of holes per demonstration), ``"per-participant"``
        (one order per participant), or int ``[P, 3]`` / ``[P, D, 3]`` orders (0 = A).
      max_steps: step limit of a session (default ``task.max_steps``).

    Returns:
      ``(sessions, truth)``: `Sessions` with ``P * D`` sessions, participant-major, ids
      ``p0000-s01`` ..., ``round`` the demonstration (0-based); and the `Demonstrations`.

    Example:
      >>> import jax
      >>> task = place_and_drill()
      >>> logs, truth = simulate_demonstrations(task, [0, 1], jax.random.PRNGKey(0), num_demonstrations=1,
      ...                                       deviation=0.0, order=[[0, 1, 2], [2, 1, 0]])
      >>> [[task.human_actions[h] for h in row[:n]] for row, n in zip(logs.human_action, logs.lengths)]
      [['place_A', 'place_B', 'place_C'], ['place_C', 'place_B', 'place_A', 'wait', 'wait', 'wait']]
      >>> [[task.robot_actions[r] for r in row[:n]] for row, n in zip(logs.robot_action, logs.lengths)]
      [['drill_A', 'drill_B', 'drill_C'], ['wait', 'wait', 'wait', 'drill_C', 'drill_B', 'drill_A']]
    """
    kinds = _type_indices(types)
    max_steps = task.max_steps if max_steps is None else int(max_steps)
    _check_options(num_demonstrations, deviation, max_steps)
    num_p, num_d = len(kinds), int(num_demonstrations)
    mode, given = _given_orders(order, num_p, num_d)
    tables = (jnp.asarray(task.next_state), jnp.asarray(task.joint_valid), jnp.asarray(task.terminal),
              jnp.asarray(STATUS), int(task.start_state))
    orders, out = _demonstrate(tables, jnp.asarray(kinds), given, key, float(deviation), num_d=num_d, order=mode,
                               max_steps=max_steps)
    x, robot, human, live, deviate, x_end = (np.asarray(a) for a in out)
    width = int(max(1, live.sum(axis=1).max(initial=0)))
    sessions = sessions_from_arrays(
        x[:, :width] * live[:, :width], robot[:, :width] * live[:, :width], human[:, :width] * live[:, :width],
        live[:, :width], np.repeat(np.arange(num_p), num_d), task, round=np.tile(np.arange(num_d), num_p),
    )
    truth = Demonstrations(kinds, np.asarray(orders), deviate[:, :width], x_end.astype(np.int32))
    return sessions, truth


def joint_sequence(sessions: Sessions) -> tuple[np.ndarray, np.ndarray]:
    """The joint sequences ``h_0, r_0, h_1, r_1, ...`` of sessions (module docstring).

    Returns:
      ``(actions, mask)``, int and bool ``[S, 2T]``: human action indices at even
      positions, robot action indices at odd ones; ``mask`` False on padding.

    Example:
      >>> import jax
      >>> task = place_and_drill()
      >>> logs, _ = simulate_demonstrations(task, [0], jax.random.PRNGKey(0), 1, deviation=0.0, order=[[1, 0, 2]])
      >>> actions, mask = joint_sequence(logs)
      >>> actions[0].tolist(), bool(mask.all())
      ([1, 1, 0, 0, 2, 2], True)
    """
    human, robot = np.asarray(sessions.human_action), np.asarray(sessions.robot_action)
    actions = np.stack([human, robot], axis=-1).reshape(human.shape[0], -1)
    mask = np.repeat(np.asarray(sessions.mask, dtype=bool), 2, axis=1)
    return actions, mask


# ------------------------------------------------------------------ an expert's rewards


def expert_rewards(d, idle_cost: float = 1.0, unsafe_cost: float = 3.0) -> np.ndarray:
    """A domain expert's reward of the robot's actions for each type: float ``[2, Z, R]``.

    On top of the task's team reward of the step (``d.reward``; 0 at the opening):

    * ``efficient`` (0): ``-idle_cost`` when the robot waits although a screw is placed and
      not drilled after the human's action (it could drill it now);
    * ``safe`` (1): ``-unsafe_cost`` when the robot drills while some hole was still empty at
      the start of the step.

    Args:
      d: `coadapt.tasks.Decisions` of place-and-drill.

    Example:
      >>> from coadapt.tasks import decisions
      >>> d = decisions(place_and_drill())
      >>> z = d.labels.index("EEE|place_A")
      >>> expert_rewards(d)[:, z].tolist()   # drill_A, drill_B, drill_C, wait
      [[-1.0, -2.0, -2.0, -2.0], [-4.0, -2.0, -2.0, -1.0]]
    """
    if d.num_states != len(STATE_LABELS) * len(HUMAN_ACTIONS) + 1:
        raise ValueError("expert_rewards: decision states of place-and-drill expected")
    base = np.asarray(d.reward, np.float64)[:, :, 0]  # [Z, R]
    out = np.stack([base, base]).copy()
    for z in range(d.num_states):
        x, h = int(d.state[z]), int(d.human[z])
        if x < 0 or x == GOAL:
            continue
        holes, human_ok, _ = apply_joint(STATUS[x], WAIT, h)
        if not human_ok:
            continue
        if (np.asarray(holes) == PLACED).any():
            out[EFFICIENT, z, WAIT] -= idle_cost
        if (STATUS[x] == EMPTY).any():
            for r in range(len(ROBOT_ACTIONS) - 1):
                if np.asarray(holes)[r] == PLACED:  # a valid drill
                    out[SAFE, z, r] -= unsafe_cost
    return out
