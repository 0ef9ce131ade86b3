"""The oscillation pilot of the BAM paper (Sec. VII-C, Fig. 6): memory k = 1 misreads people who switch back and forth.

**Runs.** The pedestrians' dance on a narrow street: a person (own mode Goal 2, the task's
preferred mode) and a robot (own mode Goal 1) who each keep their own mode, except that
after a step on which the two disagreed, each, independently with probability ``switch``,
steps aside into the other's mode *for one step*, then steps back. When both step aside
at once they disagree again, and again when both step back: the oscillation the paper
describes. The person also acts at random with probability ``eps`` (BAM's noise). Neither
ever adapts: the person always returns to the mode they followed before. A run is one
session of table carrying (the task's 30-step limit).

**Reading.** Each run is read by BAM with memory ``k`` by the exact grid posterior over the
paper's alpha grid {0, 0.25, 0.5, 0.75, 1} under a uniform prior, with ``eps`` known: the
robot's own belief of Eq. 3 at the end of the run (`coadapt.models.bam.class_counts` and
`class_log_probs`; no sampling). A run is **misread as adaptive** when that posterior puts
more than half its mass on alpha > 0.5. The step the paper names: the person steps back to
their own mode, which was also the robot's mode of the previous step (the robot stepped
aside at the same time); with k = 1 that looks like following the robot, with k = 3 the
person's majority mode over the last three steps is still their own, so it looks like what
it is.

``share`` is the misread share over runs with its Wilson 95% interval. The paper's 23% is
the share of its 30 pilot samples in which the oscillation happened (with a k = 1 robot);
our runs are made to oscillate, so the figures are not the same quantity.

Measured (``coadapt study oscillation``: seed 0, 300 runs, ``switch = 0.5``; 13 s on 2 shared
cores): misread as adaptive in 0.44 [0.38, 0.49] of the runs with k = 1, 0.06 [0.04, 0.09]
with k = 3. With ``switch = 0`` (no stepping aside) nobody is misread by either.

Letters: P runs (simulated people), T steps, Y alpha grid values, C step classes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from coadapt.errors import InputError
from coadapt.studies._stats import wilson

PAPER = {"1": 0.23}
"""BAM paper Sec. VII-C: oscillation in 23% of the k = 1 pilot samples."""

MEMORIES = (1, 3)


def oscillation_study(participants: int = 300, seed: int = 0, *, switch: float = 0.5, eps: float = 0.05,
                      memories=MEMORIES) -> dict:
    """Simulate dancing runs and count those BAM with memory k reads as adaptive (module docstring).

    Args:
      participants: runs (one simulated person each).
      seed: every random draw follows from it.
      switch: the probability of stepping aside after a disagreement (person and robot alike).
      eps: the person's noise, known to the reading.
      memories: the values of k to read with.

    Returns:
      ``{"misread": {"<k>": {"share", "ci95", "n"}}, "paper": {"1": 0.23}, "settings": {...}}``.

    Raises:
      InputError: ``participants < 1``, ``switch`` or ``eps`` outside [0, 1] (``eps`` must be
        positive: a step aside has probability zero under BAM with ``eps = 0``), a k below 1.

    Example:
      >>> out = oscillation_study(participants=60)
      >>> out["misread"]["1"]["share"] > out["misread"]["3"]["share"]
      True
    """
    from coadapt.models import bam
    from coadapt.tasks import simulate, table_carrying

    if isinstance(participants, bool) or not isinstance(participants, (int, np.integer)) or participants < 1:
        raise InputError(f"oscillation_study: participants must be an integer >= 1, got {participants!r}")
    if not 0.0 <= float(switch) <= 1.0 or not 0.0 < float(eps) <= 1.0:
        raise InputError(f"oscillation_study: switch must lie in [0, 1] and eps in (0, 1], got {switch} and {eps}")
    memories = tuple(int(k) for k in memories)
    if not memories or min(memories) < 1:
        raise InputError(f"oscillation_study: memories must be values of k >= 1, got {memories}")
    task = table_carrying()
    key_run, = jax.random.split(jax.random.PRNGKey(int(seed)), 1)
    n = int(participants)
    params = (jnp.full((n,), float(switch), jnp.float32), jnp.full((n,), float(eps), jnp.float32))
    logs, _ = simulate(task, dancing_robot(task, switch), dancing_person(task), params, key_run, 1, task.max_steps)
    grid = np.asarray(bam.DEFAULT_ALPHA_GRID)
    misread = {}
    for k in memories:
        post = grid_posterior(logs, task, k=k, eps=float(eps), alpha_grid=grid)
        adaptive = post[:, grid > 0.5].sum(axis=1) > 0.5
        misread[str(k)] = {"share": float(adaptive.mean()), "ci95": wilson(int(adaptive.sum()), n), "n": n}
    return {"misread": misread, "paper": dict(PAPER),
            "settings": {"switch": float(switch), "eps": float(eps), "max_steps": task.max_steps,
                         "misread": "posterior P(alpha > 0.5) > 0.5 (exact, paper grid, uniform prior, eps known)",
                         "ci95": "Wilson score over runs"}}


def grid_posterior(sessions, task, *, k: int, eps: float, alpha_grid) -> np.ndarray:
    """float ``[P, Y]``: each participant's exact posterior over an alpha grid (uniform prior, ``eps`` known).

    ``log p(alpha_y | steps) = counts @ class_log_probs(alpha_y, eps) + const``: BAM's
    likelihood depends on the steps only through the class counts.

    Example:
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> s = sessions_from_arrays([[4, 4, 5]], [[0, 0, 0]], [[1, 0, 0]], [[True] * 3], [0], task)
      >>> grid_posterior(s, task, k=1, eps=0.05, alpha_grid=[0.0, 1.0]).argmax(axis=1).tolist()   # it followed cw
      [1]
    """
    from coadapt.models import bam

    feats = bam.features(sessions, task, k=int(k))
    counts = bam.class_counts(feats)  # [P, C]
    log_probs = bam.class_log_probs(jnp.asarray(alpha_grid, jnp.float32), float(eps), feats.num_actions)  # [Y, C]
    log_lik = jnp.sum(jnp.where(counts[:, None, :] > 0, counts[:, None, :] * log_probs[None], 0.0), axis=-1)
    return np.asarray(jax.nn.softmax(log_lik, axis=-1), np.float64)


# ------------------------------------------------------------------ the dancers
# State of both: (own mode's action this step was taken: bool, the two disagreed: bool, the other's last action).


def _dance_init(_):
    return jnp.zeros((), bool), jnp.zeros((), bool), jnp.zeros((), jnp.int32)


def _dance_probs(own, switch, state):
    """``[2]``: own action, or the other's last one with probability ``switch`` after a disagreement in the own mode."""
    was_own, disagreed, other = state
    aside = was_own & disagreed
    p_own, p_other = jax.nn.one_hot(own, 2), jax.nn.one_hot(other, 2)
    return jnp.where(aside, switch * p_other + (1.0 - switch) * p_own, p_own)


def _person_probs(own, params, state, x):
    switch, eps = params
    return (1.0 - eps) * _dance_probs(own, switch, state) + eps / 2.0


def _person_update(own, params, state, x, a_r, a_h):
    return a_h == own, a_h != a_r, a_r.astype(jnp.int32)


def _robot_act(own, switch, state, x, key):
    return jax.random.categorical(key, jnp.log(_dance_probs(own, switch, state))).astype(jnp.int32)


def _robot_update(own, state, x, a_r, a_h):
    return a_r == own, a_h != a_r, a_h.astype(jnp.int32)


def _same(state):
    return state


def dancing_person(task):
    """The dancing person as a `coadapt.tasks.HumanPolicy` with params ``(switch [P], eps [P])`` (module docstring).

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> person = dancing_person(task)
      >>> s = person.update(None, person.init(None), 4, jnp.int32(0), jnp.int32(1))   # disagreed: robot cw, person ccw
      >>> person.probs((1.0, 0.0), s, 4).tolist()   # so it steps aside into cw
      [1.0, 0.0]
    """
    from coadapt.tasks import HumanPolicy

    own = jnp.int32(task.human_mode_action[task.preferred_mode, task.start_state])
    return HumanPolicy(init=Partial(_dance_init), probs=Partial(_person_probs, own), update=Partial(_person_update, own))


def dancing_robot(task, switch: float):
    """The dancing robot (own mode Goal 1) as a `coadapt.tasks.RobotPolicy`: the person's mirror image, without noise.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> robot = dancing_robot(table_carrying(), 0.0)
      >>> int(robot.act(robot.init(None), 4, jax.random.PRNGKey(0)))   # cw
      0
    """
    from coadapt.tasks import RobotPolicy

    own = jnp.int32(task.robot_mode_action[task.mode_index("goal1"), task.start_state])
    return RobotPolicy(init=Partial(_dance_init), start=Partial(_same),
                       act=Partial(_robot_act, own, jnp.float32(switch)), update=Partial(_robot_update, own))
