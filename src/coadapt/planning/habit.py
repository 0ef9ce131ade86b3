"""Planning against the habit/optimal blend: the best response to a known person, and the eta-MOMDP.

The person's policy (`coadapt.models.habit.action_probs`, the one definition) is folded into
the robot's dynamics. One step from world state ``x`` under robot action ``r``: the human
acts ``h`` with ``P(h | x, eta) = eta pi_d(x, h) + (1 - eta) pi_e(x, h)`` (the branch), the
world moves to ``next_state[x, r, h]`` and the team earns ``reward[x, r, h]``.

* `best_response`: ``eta`` known (one hidden value): value iteration on that MDP,
  ``V(x) = max_r sum_h P(h | x) [R(x, r, h) + gamma V(x')]`` (`coadapt.planning.mdp_values`).
* `blend_momdp`: ``eta`` hidden on a grid with a prior (e.g. the fitted population's), the
  robot's belief over it updated by Bayes' rule on each human action; solved by
  `coadapt.planning.solve`, so the robot learns how habitual its partner is while working
  with them.

The MOMDP's observed state is the task's world state (same index) and its branch the
human's action (same index), so a robot tracks it from the logs' columns directly.

Letters: X world states, R robot actions, H human actions, Y eta values.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError
from coadapt.models.habit import action_probs
from coadapt.planning.mdp import arrays_only, mdp_values
from coadapt.planning.momdp import MOMDP, validate_momdp

DEFAULT_ETA_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)


def _check_table(name, table, task):
    table = np.asarray(table, np.float64)
    shape = (task.num_states, len(task.human_actions))
    if table.shape != shape:
        raise InputError(f"{name}: expected [X, H] = {shape}, got {table.shape}")
    live = ~np.asarray(task.terminal, bool)
    if np.any(table < -1e-7) or not np.allclose(table[live].sum(1), 1.0, atol=1e-5):
        raise InputError(f"{name}: every live state's row must be probabilities summing to 1")
    return table


def blend_momdp(task, habit, optimal_p, eta_grid=DEFAULT_ETA_GRID, prior=None) -> MOMDP:
    """The MOMDP with the person's ``eta`` hidden (static) on ``eta_grid``.

    Args:
      task: a `coadapt.tasks.Task` (e.g. ``get_task("recipe")``).
      habit: ``[X, H]`` the person's habit `pi_d` (`coadapt.models.habit.habit_probs`).
      optimal_p: ``[X, H]`` the optimal model `pi_e` (`coadapt.models.habit.optimal_probs`).
      eta_grid: ``[Y]`` the values of ``eta``.
      prior: ``[Y]`` the belief before the first action (default uniform).

    Returns:
      A validated `MOMDP` with ``X`` world states, ``A = R``, ``K = H`` branches, ``Y`` eta values.

    Raises:
      coadapt.errors.InputError: bad tables, or two human actions with non-zero probability
        that lead to the same next state (the MOMDP needs the branch to be seen).

    Example:
      >>> from coadapt.tasks import get_task
      >>> from coadapt.models import habit as hb
      >>> task = get_task("recipe")
      >>> opt = hb.optimal_probs(hb.optimal(task), eps=0.1)
      >>> valid = hb.human_valid(task)
      >>> m = blend_momdp(task, valid / valid.sum(1, keepdims=True), opt)
      >>> m.num_states, m.num_actions, m.num_branches, m.num_hidden
      (29, 5, 7, 5)
    """
    habit = _check_table("habit", habit, task)
    optimal_p = _check_table("optimal_p", optimal_p, task)
    grid = np.asarray(eta_grid, np.float64).reshape(-1)
    if grid.size == 0 or np.any((grid < 0) | (grid > 1)):
        raise InputError(f"eta_grid: values in [0, 1] expected, got {grid.tolist()}")
    num_y = grid.size
    prior = np.full(num_y, 1.0 / num_y) if prior is None else np.asarray(prior, np.float64)
    if prior.shape != (num_y,) or np.any(prior < 0) or not np.isclose(prior.sum(), 1.0, atol=1e-6):
        raise InputError(f"prior: {num_y} probabilities summing to 1 expected, got {prior.tolist()}")
    num_x, num_r = task.num_states, len(task.robot_actions)
    probs = np.asarray(action_probs(grid[None, None, :], habit[:, :, None], optimal_p[:, :, None]))  # [X, H, Y]
    branch_prob = np.broadcast_to(probs[:, None], (num_x, num_r) + probs.shape[1:]).copy()  # [X, R, H, Y]
    terminal = np.asarray(task.terminal, bool)
    branch_prob[terminal] = 0.0
    branch_prob[terminal, :, 0, :] = 1.0
    reward = np.einsum("xrhy,xrh->xry", branch_prob, np.asarray(task.reward, np.float64))
    reward[terminal] = 0.0
    m = MOMDP(
        successor=jnp.asarray(task.next_state, jnp.int32),
        branch_prob=jnp.asarray(branch_prob, jnp.float32),
        observation=jnp.ones((num_x, num_r, num_y, 1), jnp.float32),
        reward=jnp.asarray(reward, jnp.float32),
        terminal=jnp.asarray(terminal),
        discount=jnp.asarray(task.discount, jnp.float32),
        initial_state=jnp.asarray(task.start_state, jnp.int32),
        initial_belief=jnp.asarray(prior / prior.sum(), jnp.float32),
        state_labels=tuple(map(str, task.state_labels)),
        action_labels=tuple(task.robot_actions),
        hidden_labels=tuple(f"eta{v:g}" for v in grid),
        observation_labels=("none",),
    )
    try:
        validate_momdp(m)
    except ValueError as e:
        raise InputError(f"blend_momdp: {e}") from None
    return m


class BestResponse(NamedTuple):
    """The robot's optimal policy against a known person.

    Attributes:
      q: float32 ``[X, R]`` the robot's Q values.
      values: float32 ``[X]`` ``max_r q``.
      actions: int32 ``[X]`` the greedy robot action (ties: the lowest index).
      residual: the value iteration's last sup-norm change.
    """

    q: np.ndarray
    values: np.ndarray
    actions: np.ndarray
    residual: float


def best_response(task, human_probs, tol: float = 1e-6) -> BestResponse:
    """The exact best response to a person acting by ``human_probs`` ``[X, H]`` (e.g. one eta's blend).

    Example:
      >>> from coadapt.tasks import get_task
      >>> from coadapt.models import habit as hb
      >>> task = get_task("recipe")
      >>> opt = hb.optimal_probs(hb.optimal(task), eps=0.0)
      >>> br = best_response(task, opt)       # a partner who picks any of the 3 best first actions
      >>> task.robot_actions[int(br.actions[task.start_state])]   # reaching a cup risks a conflict
      'wait'
    """
    probs = _check_table("human_probs", human_probs, task)
    m = blend_momdp(task, probs, probs, eta_grid=(1.0,))
    out = mdp_values(arrays_only(m), tol=tol)
    q = np.asarray(out.q[:, :, 0])
    return BestResponse(q, q.max(axis=1), np.argmax(q >= q.max(axis=1, keepdims=True) - 1e-6, axis=1).astype(np.int32),
                        float(out.residual))


def policy_value(task, human_probs, actions, tol: float = 1e-8, max_sweeps: int = 100_000) -> np.ndarray:
    """float64 ``[X]`` the exact value of the robot's action table ``actions`` ``[X]`` against a
    person acting by ``human_probs`` ``[X, H]`` (iterative policy evaluation).

    Example:
      >>> from coadapt.tasks import get_task
      >>> from coadapt.models import habit as hb
      >>> task = get_task("recipe")
      >>> opt = hb.optimal_probs(hb.optimal(task), eps=0.1)
      >>> br = best_response(task, opt)
      >>> bool(abs(policy_value(task, opt, br.actions)[0] - br.values[0]) < 1e-3)
      True
    """
    probs = _check_table("human_probs", human_probs, task)
    actions = np.asarray(actions, np.int64)
    xs = np.arange(task.num_states)
    reward = np.asarray(task.reward, np.float64)[xs, actions]  # [X, H]
    nxt = np.asarray(task.next_state)[xs, actions]  # [X, H]
    live = ~np.asarray(task.terminal, bool)
    v = np.zeros(task.num_states)
    for _ in range(int(max_sweeps)):
        v_new = np.where(live, (probs * (reward + task.discount * v[nxt])).sum(1), 0.0)
        if np.abs(v_new - v).max() < tol:
            return v_new
        v = v_new
    return v
