"""The habit/optimal blend (Koppula et al., Sec. 4; SPEC section 8): the one definition of the person.

Three human models of a collaborative object task (`coadapt.tasks.objects`), each a table
of action probabilities ``[X, H]`` over the world states:

* *habit* ``pi_d(x, a)``: the person's own counts in their ``solo`` sessions, normalised;
  uniform over the valid actions in a state never seen there (`habit_probs`);
* *eps-optimal* ``pi_e(x, a)``: with ``q_h(x, a) = max_r Q(x, a, r)`` of the team's optimal
  joint-action Q (`team_q`, float64 value iteration), the valid actions within 1e-6 of the
  best share ``1 - eps`` and ``eps`` is spread evenly over all valid actions
  (`eps_optimal_probs`); or, as an option, *Boltzmann-rational* with inverse temperature
  ``beta``: ``pi_e ∝ exp(beta q_h)`` over the valid actions (`boltzmann_probs`);
* *adaptive* (Eq. 3): ``eta pi_d + (1 - eta) pi_e``, ``eta`` in [0, 1] per person
  (`action_probs`).

`action_probs` is what the simulator samples (`human_policy`), what the numpyro model
scores (`coadapt.models.habit_model`) and what the planners fold into the robot's
dynamics (`coadapt.planning.habit`).

Letters: X world states, H human actions, R robot actions, P participants.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError

TIE_TOLERANCE = 1e-6
"""Valid human actions whose ``q_h`` is within this of the best share the optimal mass (SPEC 8)."""
SOLO, JOINT = "solo", "joint"
"""The ``condition`` of a session alone (robot ``wait`` throughout) and of one with a robot."""
RATIONALITY = ("eps", "boltzmann")


def human_valid(task) -> np.ndarray:
    """bool ``[X, H]``: the human actions valid in each world state (the task's ``valid``)."""
    return np.asarray(task.joint_valid, bool).any(axis=1)


def team_q(task, tol: float = 1e-10, max_sweeps: int = 100_000) -> np.ndarray:
    """float64 ``[X, H, R]`` the team's optimal joint-action Q by value iteration.

    ``Q(x, h, r) = reward[x, r, h] + discount * V(next_state[x, r, h])`` with
    ``V(x) = max_{h, r} Q(x, h, r)`` and ``V = 0`` (and ``Q = 0``) in terminal states. Run in
    float64 with x64 enabled (the 1e-6 tie tolerance needs it) as one jitted ``while_loop``.

    Example:
      >>> from coadapt.tasks import get_task
      >>> q = team_q(get_task("recipe"))
      >>> q.shape, q.dtype
      ((29, 7, 5), dtype('float64'))
    """
    with jax.enable_x64(True):
        q = _team_q(jnp.asarray(task.next_state), jnp.asarray(task.reward, jnp.float64), jnp.asarray(task.terminal),
                    jnp.float64(task.discount), jnp.float64(tol), int(max_sweeps))
        return np.asarray(q, np.float64)


@jax.jit
def _team_q_sweep(next_state, reward, terminal, discount, v):
    q = jnp.swapaxes(reward, 1, 2) + discount * jnp.swapaxes(v[next_state], 1, 2)  # [X, H, R]
    return jnp.where(terminal[:, None, None], 0.0, q)


def _team_q(next_state, reward, terminal, discount, tol, max_sweeps):
    def cond(carry):
        _, delta, n = carry
        return (delta > tol) & (n < max_sweeps)

    def body(carry):
        v, _, n = carry
        v_new = _team_q_sweep(next_state, reward, terminal, discount, v).max(axis=(1, 2))
        return v_new, jnp.max(jnp.abs(v_new - v)), n + 1

    v0 = jnp.zeros(next_state.shape[0], reward.dtype)
    v, _, _ = jax.lax.while_loop(cond, body, (v0, jnp.asarray(jnp.inf, reward.dtype), 0))
    return _team_q_sweep(next_state, reward, terminal, discount, v)


def human_q(task) -> np.ndarray:
    """float64 ``[X, H]``: ``q_h(x, a) = max_r Q(x, a, r)`` (paper Eq. 2)."""
    return team_q(task).max(axis=2)


def best_actions(q_h, valid, tol: float = TIE_TOLERANCE) -> np.ndarray:
    """bool ``[X, H]``: the valid actions within ``tol`` of the best valid ``q_h`` (float64)."""
    q_h = np.asarray(q_h, np.float64)
    valid = np.asarray(valid, bool)
    top = np.where(valid, q_h, -np.inf).max(axis=1, keepdims=True)
    return valid & (q_h >= top - tol)


class Optimal(NamedTuple):
    """What the eps-optimal and Boltzmann models need of a task.

    Attributes:
      q_h: float32 ``[X, H]`` ``max_r Q(x, a, r)``.
      best: float32 ``[X, H]`` 1 on the best valid actions (`best_actions`).
      valid: float32 ``[X, H]`` 1 on the valid actions.
    """

    q_h: jax.Array
    best: jax.Array
    valid: jax.Array


def optimal(task) -> Optimal:
    """The `Optimal` tables of a task (the team's Q solved once, in float64)."""
    q = human_q(task)
    valid = human_valid(task)
    return Optimal(jnp.asarray(q, jnp.float32), jnp.asarray(best_actions(q, valid), jnp.float32),
                   jnp.asarray(valid, jnp.float32))


def eps_optimal_probs(best, valid, eps):
    """``[..., H]`` eps-optimal probabilities: ``(1 - eps) best / #best + eps valid / #valid``.

    Example:
      >>> import jax.numpy as jnp
      >>> [round(p, 4) for p in eps_optimal_probs(jnp.array([0., 1, 1, 0]), jnp.array([1., 1, 1, 0]), 0.3).tolist()]
      [0.1, 0.45, 0.45, 0.0]
    """
    eps = jnp.asarray(eps)[..., None] if jnp.ndim(eps) else eps
    return (1.0 - eps) * best / best.sum(-1, keepdims=True) + eps * valid / valid.sum(-1, keepdims=True)


def boltzmann_probs(q_h, valid, beta):
    """``[..., H]`` Boltzmann-rational probabilities ``∝ exp(beta q_h)`` over the valid actions."""
    beta = jnp.asarray(beta)[..., None] if jnp.ndim(beta) else beta
    logits = jnp.where(valid > 0, beta * q_h, -jnp.inf)
    return jax.nn.softmax(logits, axis=-1)


def optimal_probs(tables: Optimal, rationality: str = "eps", *, eps=0.1, beta=1.0):
    """``[..., H]`` the optimal model's probabilities on `Optimal` tables (or rows of them)."""
    if rationality == "eps":
        return eps_optimal_probs(tables.best, tables.valid, eps)
    if rationality == "boltzmann":
        return boltzmann_probs(tables.q_h, tables.valid, beta)
    raise InputError(f"rationality={rationality!r}: expected one of {', '.join(RATIONALITY)}")


def action_probs(eta, habit, optimal_p):
    """The adaptive person (Eq. 3): ``eta * habit + (1 - eta) * optimal``, elementwise.

    Args:
      eta: the probability of following habit; broadcast as NumPy does (give ``eta[..., None]``
        to apply one eta per row of ``[..., H]`` tables).
      habit: `habit_probs` entries (e.g. ``[..., H]`` rows).
      optimal_p: `optimal_probs` entries, the same shape.

    Example:
      >>> import jax.numpy as jnp
      >>> action_probs(0.25, jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0])).tolist()
      [0.25, 0.75]
    """
    return eta * habit + (1.0 - eta) * optimal_p


def habit_counts(sessions, task, condition: str = SOLO) -> np.ndarray:
    """float ``[P, X, H]`` each participant's action counts in their sessions of ``condition``."""
    cond = np.asarray(sessions.condition).astype(str)
    keep = cond == condition
    counts = np.zeros((sessions.num_participants, task.num_states, len(task.human_actions)))
    mask = np.asarray(sessions.mask, bool) & keep[:, None]
    s_idx, t_idx = np.nonzero(mask)
    np.add.at(counts, (np.asarray(sessions.participant)[s_idx], np.asarray(sessions.state)[s_idx, t_idx],
                       np.asarray(sessions.human_action)[s_idx, t_idx]), 1.0)
    return counts


def habit_probs(counts, valid) -> np.ndarray:
    """float32 ``[..., X, H]`` the habit model: counts normalised; uniform over valid where unseen.

    Example:
      >>> import numpy as np
      >>> habit_probs(np.array([[3., 1, 0], [0, 0, 0]]), np.array([[1, 1, 1], [1, 0, 1]], bool)).tolist()
      [[0.75, 0.25, 0.0], [0.5, 0.0, 0.5]]
    """
    counts = np.asarray(counts, np.float64)
    valid = np.broadcast_to(np.asarray(valid, bool), counts.shape)
    total = counts.sum(-1, keepdims=True)
    uniform = valid / np.maximum(valid.sum(-1, keepdims=True), 1)
    return np.where(total > 0, counts / np.where(total > 0, total, 1.0), uniform).astype(np.float32)


def participant_habits(sessions, task) -> np.ndarray:
    """float32 ``[P, X, H]`` every participant's habit from their ``solo`` sessions (SPEC 8)."""
    return habit_probs(habit_counts(sessions, task, SOLO), human_valid(task))


# --- simulated people ----------------------------------------------------------------------


class Params(NamedTuple):
    """Per-participant blend parameters (leading axis ``[P]``).

    Attributes:
      eta: ``[P]`` the probability of following habit.
      habit: ``[P, X, H]`` each person's habit table.
      optimal: ``[P, X, H]`` each person's optimal-model table (usually the same for all).
    """

    eta: jax.Array
    habit: jax.Array
    optimal: jax.Array

    @classmethod
    def create(cls, eta, habit, optimal_p) -> "Params":
        eta = jnp.atleast_1d(jnp.asarray(eta, jnp.float32))
        num = eta.shape[0]
        habit = jnp.asarray(habit, jnp.float32)
        optimal_p = jnp.asarray(optimal_p, jnp.float32)
        return cls(eta, jnp.broadcast_to(habit, (num,) + habit.shape[-2:]) if habit.ndim == 2 else habit,
                   jnp.broadcast_to(optimal_p, (num,) + optimal_p.shape[-2:]))


def _policy_init(params):
    return jnp.zeros((), jnp.int32)


def _policy_probs(params, state, x):
    return action_probs(params.eta, params.habit[x], params.optimal[x])


def _policy_update(params, state, x, a_r, a_h):
    return state


def human_policy(task=None):
    """The blend as a `coadapt.tasks.HumanPolicy`: samples from `action_probs` (memoryless).

    The same policy plays a habit follower (``eta = 1``), an eps-optimal person (``eta = 0``)
    and everyone between; its tables travel in `Params`.

    Example:
      >>> import jax
      >>> from coadapt.tasks import get_task, simulate
      >>> from coadapt.tasks.robots import state_table_robot
      >>> task = get_task("recipe")
      >>> tables = optimal(task)
      >>> p_opt = optimal_probs(tables, eps=0.0)
      >>> people = Params.create([0.0], p_opt, p_opt)            # a perfectly optimal partner
      >>> wait = state_table_robot([task.robot_actions.index("wait")] * task.num_states)
      >>> logs, out = simulate(task, wait, human_policy(task), people, jax.random.PRNGKey(0))
      >>> int(out.mask.sum())                                    # alone, the shortest path: 6 steps
      6
    """
    from coadapt.tasks.simulate import HumanPolicy

    partial_ = jax.tree_util.Partial
    return HumanPolicy(init=partial_(_policy_init), probs=partial_(_policy_probs), update=partial_(_policy_update))


def solo_styles(task, key, num: int, sharpness: float = 3.0) -> jax.Array:
    """``[P, X, H]`` simulated people's own way of doing the task alone (their latent habit).

    Each person ranks the actions with Gaussian scores ``z_a`` (the same in every state) and
    acts ``∝ exp(sharpness * z_a)`` over the valid actions, ``wait`` scored lowest; their solo
    sessions, counted, give the habit the models see (`participant_habits`).
    """
    valid = jnp.asarray(human_valid(task), jnp.float32)
    scores = jax.random.normal(key, (num, len(task.human_actions)))
    if "wait" in task.human_actions:
        scores = scores.at[:, task.human_actions.index("wait")].set(-jnp.inf)
    logits = jnp.where(valid[None] > 0, sharpness * scores[:, None, :], -jnp.inf)  # [P, X, H]
    only_wait = ~jnp.isfinite(logits).any(-1, keepdims=True)
    probs = jax.nn.softmax(jnp.where(only_wait, jnp.where(valid[None] > 0, 0.0, -jnp.inf), logits), axis=-1)
    return probs


class Study(NamedTuple):
    """A simulated study of the blend: the logs and the truth behind them.

    Attributes:
      sessions: `coadapt.logs.Sessions`, each person's ``solo`` sessions then their ``joint`` ones.
      params: `Params` the people acted by in the joint sessions (their habit is the one
        their solo sessions show, as the model assumes).
      styles: ``[P, X, H]`` the latent solo styles the solo sessions were drawn from.
    """

    sessions: object
    params: Params
    styles: jax.Array


def simulate_study(task, key, eta, *, eps=0.1, solo_sessions: int = 5, joint_sessions: int = 10, robot=None,
                   rationality: str = "eps", beta: float = 1.0, sharpness: float = 3.0) -> Study:
    """Simulate people with known ``eta``: solo sessions by their own style, then joint ones by the blend.

    Each person first works alone (``solo``, the robot waiting) by a latent style
    (`solo_styles`); their habit ``pi_d`` is the counts of those sessions (SPEC 8). Then they
    work with ``robot`` (default: `coadapt.tasks.robots.random_robot`) by Eq. 3 with their
    ``eta`` and the task's optimal model.

    Args:
      task: an object task (`coadapt.tasks.objects`).
      key: PRNG key.
      eta: ``[P]`` each person's probability of following habit.
      eps, rationality, beta: the optimal model (eps-optimal, or Boltzmann with ``beta``);
        ``eps`` is one value for everyone or ``[P]`` values, one per person.
      solo_sessions, joint_sessions: sessions per person.
      robot: the joint sessions' robot.
      sharpness: how strongly the latent styles prefer their favourite actions.

    Example:
      >>> import jax
      >>> from coadapt.tasks import get_task
      >>> study = simulate_study(get_task("recipe"), jax.random.PRNGKey(0), [0.2, 0.9], solo_sessions=2, joint_sessions=3)
      >>> study.sessions.condition.tolist()[:5]
      ['solo', 'solo', 'joint', 'joint', 'joint']
    """
    from coadapt.logs.sessions import sessions_from_arrays
    from coadapt.tasks.robots import random_robot, state_table_robot
    from coadapt.tasks.simulate import rollout, task_arrays

    eta = jnp.atleast_1d(jnp.asarray(eta, jnp.float32))
    num = int(eta.shape[0])
    eps = np.asarray(eps, np.float32)
    if eps.ndim > 1 or (eps.ndim == 1 and eps.shape[0] != num):
        raise InputError(f"eps of shape {eps.shape}: one value, or one per person ([{num}]) expected")
    key_style, key_solo, key_joint = jax.random.split(key, 3)
    styles = solo_styles(task, key_style, num, sharpness)
    arrays = task_arrays(task)
    person = human_policy(task)
    wait = task.robot_actions.index("wait") if "wait" in task.robot_actions else 0
    alone = state_table_robot(np.full(task.num_states, wait, np.int32))
    solo = rollout(arrays, alone, person, Params(jnp.ones(num), styles, styles), key_solo, int(solo_sessions), task.max_steps)
    parts = [solo]
    counts = np.zeros((num, task.num_states, len(task.human_actions)))
    mask = np.asarray(solo.mask)
    p_idx, _, _ = np.nonzero(mask)
    np.add.at(counts, (p_idx, np.asarray(solo.state)[mask], np.asarray(solo.human_action)[mask]), 1.0)
    habit = jnp.asarray(habit_probs(counts, human_valid(task)))
    opt = optimal_probs(optimal(task), rationality, eps=jnp.asarray(eps)[:, None] if eps.ndim else float(eps), beta=beta)
    params = Params.create(eta, habit, opt)
    if int(joint_sessions):
        parts.append(rollout(arrays, robot if robot is not None else random_robot(task), person, params, key_joint,
                             int(joint_sessions), task.max_steps))
    width = max(int(np.asarray(p.mask).sum(-1).max()) for p in parts)
    cat = lambda name: np.concatenate([np.asarray(getattr(p, name))[:, :, :width] for p in parts], axis=1)  # noqa: E731
    num_s = sum(int(p.state.shape[1]) for p in parts)
    flat = lambda a: a.reshape(num * num_s, width)  # noqa: E731
    condition = np.tile(np.array([SOLO] * int(solo_sessions) + [JOINT] * (num_s - int(solo_sessions))), num)
    sessions = sessions_from_arrays(flat(cat("state")), flat(cat("robot_action")), flat(cat("human_action")),
                                    flat(cat("mask")), np.repeat(np.arange(num), num_s), task, condition=condition,
                                    round=np.tile(np.arange(num_s), num))
    return Study(sessions, params, styles)
