"""A human type's action probabilities at the robot's decision states: the one definition.

A type is a Markov chain over joint-action tokens (`coadapt.models.types_data`): human tokens
``0 .. H-1``, robot tokens ``H .. H+R-1``. The human's next action follows the robot's
action, so at decision state ``z`` (`coadapt.tasks.decisions`), after robot action ``r``,

    P(h | z, r, type k) ∝ transition[k, H + r, h] * human_valid[z, r, h]

the chain's row of the robot token, restricted to human tokens and to the actions valid
where they are taken (renormalised: the chain also puts mass on tokens that cannot come
next). At the opening the row is the start distribution ``start[k, :H]``. A row with no
mass left on valid actions is uniform over them (it cannot happen with a Dirichlet-smoothed
or sampled chain, whose probabilities are all positive).

The type-MOMDP's branch probabilities, the observation model of a new user's type, the
type MDPs of inverse RL and the simulated users of a type are all this table.

Letters: K types, Z decision states, R robot actions, H human actions, V = H + R tokens.
"""

from __future__ import annotations

import jax.numpy as jnp

from coadapt.errors import InputError


def human_probs(decisions, start, transition):
    """``P(h | z, r, type k)``: float ``[K, Z, R, H]`` (see the module docstring).

    Args:
      decisions: `coadapt.tasks.Decisions` of a human-first task.
      start: ``[K, V]`` each type's start distribution over tokens.
      transition: ``[K, V, V]`` each type's token transition matrix.

    Example:
      >>> import numpy as np
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("place-and-drill"))
      >>> t = np.full((1, 8, 8), 1 / 8)
      >>> t[0, 4 + 3] = [0.7, 0.1, 0.1, 0.1, 0, 0, 0, 0]   # after the robot waits: mostly place_A
      >>> p = human_probs(d, np.full((1, 8), 1 / 8), t)
      >>> z = d.labels.index("EEE|place_B")
      >>> np.asarray(p[0, z, 3], dtype=float).round(3).tolist()   # wait at EPE: place_A, place_C or wait
      [0.778, 0.0, 0.111, 0.111]
    """
    if not decisions.human_first:
        raise InputError("human_probs: the types' chains describe human-first tasks (the human's action follows the "
                         "robot's token); this task's two act at once")
    start, transition = jnp.asarray(start), jnp.asarray(transition)
    num_z, num_r, num_h = decisions.successor.shape
    if start.ndim != 2 or transition.ndim != 3 or start.shape[1] != num_h + num_r or transition.shape[1:] != (num_h + num_r,) * 2:
        raise InputError(f"human_probs: start [K, {num_h + num_r}] and transition [K, {num_h + num_r}, {num_h + num_r}] "
                         f"expected for this task, got {start.shape} and {transition.shape}")
    after_robot = transition[:, num_h:, :num_h]  # [K, R, H]
    opening = jnp.broadcast_to(start[:, None, :num_h], after_robot.shape)
    is_opening = jnp.arange(num_z) == decisions.start
    rows = jnp.where(is_opening[None, :, None, None], opening[:, None], after_robot[:, None])  # [K, Z, R, H]
    valid = jnp.asarray(decisions.human_valid)[None]
    mass = jnp.where(valid, rows, 0.0)
    total = mass.sum(axis=-1, keepdims=True)
    uniform = valid / jnp.maximum(valid.sum(axis=-1, keepdims=True), 1)
    return jnp.where(total > 0, mass / jnp.where(total > 0, total, 1.0), uniform)
