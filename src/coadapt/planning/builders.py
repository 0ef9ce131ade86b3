"""MOMDP builders: BAM's table-carrying MOMDP (BAM paper Sec. V) and the tiger POMDP.

`bam_momdp` enumerates the observed states ``x = (world state, BAM history)`` by
breadth-first search from the start, so only reachable states exist. The branch of a
step is the human's action; its probability is `coadapt.models.bam.action_probs`
(through `bam.mode_actions`), the one definition of the human's policy, and the next
history is `bam.observe`.

Letters: X observed states, Y alpha values, A robot actions, K branches (human
actions), L history length (BAM's k).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.models import bam
from coadapt.planning.momdp import MOMDP



class BamStates(NamedTuple):
    """The observed states of a BAM MOMDP, in the order of its index.

    Attributes:
      world: int32 ``[X]`` the task's world state (table angle).
      human_modes: int32 ``[X, L]`` the history's human modes, oldest first (-1 empty).
      robot_modes: int32 ``[X, L]`` the history's robot modes.
      keys: int32 ``[X]`` sorted codes of the states (for `state_index`).
      order: int32 ``[X]`` the state index of each sorted key.
      num_modes: M (static).
    """

    world: jax.Array
    human_modes: jax.Array
    robot_modes: jax.Array
    keys: jax.Array
    order: jax.Array
    num_modes: int


def _code(world, human_modes, robot_modes, num_modes: int):
    """Integer code of ``(world, history)``: base ``M+1`` digits (mode + 1) after the world state."""
    digits = jnp.concatenate([human_modes, robot_modes], axis=-1) + 1
    base = num_modes + 1
    powers = base ** jnp.arange(digits.shape[-1] - 1, -1, -1)
    return world * base ** digits.shape[-1] + (digits * powers).sum(-1)


@jax.jit
def state_index(states: BamStates, world, history: bam.History):
    """Index of the observed state ``(world, history)``, or -1 if it is not in the MOMDP.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> states = bam_states(task, k=3)
      >>> int(state_index(states, task.start_state, bam.empty_history(3)))
      0
    """
    code = _code(jnp.asarray(world), history.human_modes, history.robot_modes, states.num_modes)
    pos = jnp.clip(jnp.searchsorted(states.keys, code), 0, states.keys.shape[0] - 1)
    return jnp.where(states.keys[pos] == code, states.order[pos], -1)


@jax.jit
def _expand(tables, world, human_modes, robot_modes, next_state):
    """All successors of a frontier: ``[F, R, H]`` world states and histories."""
    num_r, num_h = next_state.shape[1], next_state.shape[2]

    def one(x, hm, rm):
        def pair(a_r, a_h):
            h = bam.observe(tables, bam.History(hm, rm), x, a_r, a_h)
            return next_state[x, a_r, a_h], h.human_modes, h.robot_modes

        a_r, a_h = jnp.meshgrid(jnp.arange(num_r), jnp.arange(num_h), indexing="ij")
        return jax.vmap(jax.vmap(pair))(a_r, a_h)

    return jax.vmap(one)(world, human_modes, robot_modes)


_CHUNK = 256


def _enumerate(task, k: int):
    """BFS over (world, history) from the start; returns numpy arrays in BFS order and successors."""
    tables = bam.task_tables(task)
    empty = np.asarray(bam.empty_history(k).human_modes)
    start = (int(task.start_state), tuple(empty), tuple(empty))
    index = {start: 0}
    states = [start]
    succ_rows = []
    frontier = [0]
    next_state = jnp.asarray(task.next_state)
    terminal = np.asarray(task.terminal)
    num_r, num_h = task.next_state.shape[1], task.next_state.shape[2]
    while frontier:
        live = [i for i in frontier if not terminal[states[i][0]]]
        for i in frontier:
            if terminal[states[i][0]]:
                succ_rows.append((i, np.full((num_r, num_h), i, np.int64)))
        if not live:
            break
        size = -(-len(live) // _CHUNK) * _CHUNK  # pad to whole chunks: one compilation
        pad = live + [live[0]] * (size - len(live))
        w = np.asarray([states[i][0] for i in pad], np.int32)
        hm = np.asarray([states[i][1] for i in pad], np.int32).reshape(size, k)
        rm = np.asarray([states[i][2] for i in pad], np.int32).reshape(size, k)
        parts = [_expand(tables, w[c:c + _CHUNK], hm[c:c + _CHUNK], rm[c:c + _CHUNK], next_state) for c in range(0, size, _CHUNK)]
        nw, nhm, nrm = (np.concatenate([np.asarray(p[i]) for p in parts]) for i in range(3))
        new_frontier = []
        for row, i in enumerate(live):
            succ = np.empty((num_r, num_h), np.int64)
            for a in range(num_r):
                for h in range(num_h):
                    s = (int(nw[row, a, h]), tuple(int(v) for v in nhm[row, a, h]), tuple(int(v) for v in nrm[row, a, h]))
                    j = index.get(s)
                    if j is None:
                        j = index[s] = len(states)
                        states.append(s)
                        new_frontier.append(j)
                    succ[a, h] = j
            succ_rows.append((i, succ))
        frontier = new_frontier
    successor = np.zeros((len(states), num_r, num_h), np.int32)
    for i, s in succ_rows:
        successor[i] = s
    world = np.array([s[0] for s in states], np.int32)
    hm = np.array([s[1] for s in states], np.int32).reshape(len(states), k)
    rm = np.array([s[2] for s in states], np.int32).reshape(len(states), k)
    return world, hm, rm, successor


def bam_states(task, k: int = 3) -> BamStates:
    """The observed states of `bam_momdp` (same order), with a lookup from the live history."""
    world, hm, rm, _ = _enumerate(task, k)
    return _states_from(task, world, hm, rm)


def _states_from(task, world, hm, rm) -> BamStates:
    num_modes = len(task.modes)
    if (len(task.state_labels) + 1) * (num_modes + 1) ** (2 * hm.shape[1]) >= 2**31:
        raise ValueError("bam_states: history too long for int32 state codes")
    codes = np.asarray(_code(jnp.asarray(world), jnp.asarray(hm), jnp.asarray(rm), num_modes))
    order = np.argsort(codes, kind="stable")
    return BamStates(
        jnp.asarray(world), jnp.asarray(hm), jnp.asarray(rm), jnp.asarray(codes[order], jnp.int32),
        jnp.asarray(order, jnp.int32), num_modes,
    )


def _label(task, world, hm, rm) -> str:
    slot = lambda m: "n" if m < 0 else str(int(m))
    return f"s{task.state_labels[world]}_h{''.join(map(slot, hm))}_r{''.join(map(slot, rm))}"


@partial(jax.jit, static_argnames=("num_h",))
def _human_probs(tables, history, world, preferred, alpha, eps, num_h):
    """``[X, Y, H]`` BAM's action probabilities in every observed state, for every alpha."""
    amh, amr = jax.vmap(lambda h, s: bam.mode_actions(tables, h, s, preferred))(history, world)
    return bam.action_probs(alpha[None, :], eps, amh[:, None], amr[:, None], num_h)


def bam_momdp(task, k: int = 3, alpha_grid=bam.DEFAULT_ALPHA_GRID, eps: float = 0.05, prior=None) -> MOMDP:
    """The BAM MOMDP of a task (BAM paper Sec. V): alpha hidden, (world, history) observed.

    One step from ``x = (s, h)`` under robot action ``a``: the human acts ``a_h`` with
    ``P(a_h | x, alpha) = bam.action_probs(alpha, eps, *bam.mode_actions(h, s))``; the branch
    is ``a_h``, the next state ``(task.next_state[s, a, a_h], bam.observe(h, s, a, a_h))``,
    and the reward ``E_{a_h}[task.reward[s, a, a_h]]``. Goals are absorbing with value 0.

    Args:
      task: a `coadapt.tasks.Task` with modes (e.g. `table_carrying()`).
      k: BAM's history length.
      alpha_grid: the hidden values, ``[Y]``.
      eps: BAM's noise.
      prior: ``[Y]`` prior over the grid (default uniform).

    Returns:
      A `MOMDP` with ``X`` = the reachable (world, history) pairs (state 0 is the start;
      541 for the default table-carrying task with k = 3), ``A = K`` = the task's actions, ``O = 1``.
      `bam_states` gives the (world, history) of each index.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> m = bam_momdp(table_carrying(), k=3)
      >>> m.num_states, m.num_actions, m.num_branches, m.num_hidden
      (541, 2, 2, 5)
    """
    task.require_modes("BAM")
    world, hm, rm, successor = _enumerate(task, int(k))
    num_h = len(task.human_actions)
    alpha = jnp.asarray(alpha_grid, jnp.float32)
    probs = _human_probs(bam.task_tables(task), bam.History(jnp.asarray(hm), jnp.asarray(rm)), jnp.asarray(world),
                         task.preferred_mode, alpha, eps, num_h)
    probs = np.asarray(probs, np.float64)  # [X, Y, H]
    num_x, num_a, num_y = len(world), len(task.robot_actions), alpha.shape[0]
    branch_prob = np.broadcast_to(np.transpose(probs, (0, 2, 1))[:, None], (num_x, num_a, num_h, num_y)).copy()
    terminal = np.asarray(task.terminal)[world]
    branch_prob[terminal] = 0.0
    branch_prob[terminal, :, 0, :] = 1.0
    step_reward = np.asarray(task.reward, np.float64)[world]  # [X, A, K]
    reward = np.einsum("xaky,xak->xay", branch_prob, step_reward)
    reward[terminal] = 0.0
    if prior is None:
        prior = np.full(num_y, 1.0 / num_y)
    prior = np.asarray(prior, np.float64)
    if prior.shape != (num_y,) or np.any(prior < 0) or not np.isclose(prior.sum(), 1.0):
        raise ValueError(f"bam_momdp: prior must be [Y={num_y}] probabilities, got {prior}")
    return MOMDP(
        successor=jnp.asarray(successor),
        branch_prob=jnp.asarray(branch_prob, jnp.float32),
        observation=jnp.ones((num_x, num_a, num_y, 1), jnp.float32),
        reward=jnp.asarray(reward, jnp.float32),
        terminal=jnp.asarray(terminal),
        discount=jnp.asarray(task.discount, jnp.float32),
        initial_state=jnp.asarray(0, jnp.int32),
        initial_belief=jnp.asarray(prior / prior.sum(), jnp.float32),
        hidden_transition=None,
        state_labels=tuple(_label(task, w, h, r) for w, h, r in zip(world, hm, rm)),
        action_labels=tuple(task.robot_actions),
        hidden_labels=tuple(f"alpha{float(a):g}" for a in np.asarray(alpha_grid)),
        observation_labels=("none",),
    )


def tiger_momdp(discount: float = 0.95) -> MOMDP:
    """The tiger POMDP (Kaelbling, Littman, Cassandra 1998) as a MOMDP with ``X = K = 1``.

    Hidden: tiger-left, tiger-right. Actions: listen (-1, hears the tiger's side with
    probability 0.85), open-left, open-right (+10 / -100; the problem then resets).

    Example:
      >>> m = tiger_momdp()
      >>> m.num_hidden, m.num_actions, m.num_observations
      (2, 3, 2)
    """
    listen = np.eye(2)
    reset = np.full((2, 2), 0.5)
    trans = np.stack([listen, reset, reset])  # [A, Y, Y]
    obs = np.stack([[[0.85, 0.15], [0.15, 0.85]], np.full((2, 2), 0.5), np.full((2, 2), 0.5)])  # [A, Y', O]
    reward = np.array([[-1.0, -1.0], [-100.0, 10.0], [10.0, -100.0]])  # [A, Y]
    return MOMDP(
        successor=jnp.zeros((1, 3, 1), jnp.int32),
        branch_prob=jnp.ones((1, 3, 1, 2), jnp.float32),
        observation=jnp.asarray(obs[None], jnp.float32),
        reward=jnp.asarray(reward[None], jnp.float32),
        terminal=jnp.zeros((1,), bool),
        discount=jnp.asarray(discount, jnp.float32),
        initial_state=jnp.asarray(0, jnp.int32),
        initial_belief=jnp.asarray([0.5, 0.5], jnp.float32),
        hidden_transition=jnp.asarray(trans[None, :, None], jnp.float32),
        state_labels=("s",),
        action_labels=("listen", "open_left", "open_right"),
        hidden_labels=("tiger_left", "tiger_right"),
        observation_labels=("hear_left", "hear_right"),
    )
