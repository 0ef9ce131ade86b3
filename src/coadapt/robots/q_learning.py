"""Distributed Q-learning against simulated people (Koppula et al., Sec. 3.1 and 4): the paper's learning baseline.

Each agent keeps a local table, the robot ``q_r [X, R]`` and the human ``q_h [X, H]``, and
updates it from the joint step ``(s, a_h, a_r) -> (r, s')`` only when that increases it
(Lauer & Riedmiller 2000; paper Eq. 1)::

    q_j(s, a_j) <- max(q_j(s, a_j), r + gamma * max_a q_j(s', a)),   j in {r, h}

with ``max_a q_j(s', a) = 0`` when ``s'`` is terminal. In a deterministic cooperative game
whose joint actions are all tried, the tables converge to the max-projections of the
team's optimal joint-action values (Eq. 2)::

    q_r(s, a) = max_h Q(s, h, a),   q_h(s, a) = max_r Q(s, a, r).

The tables start at the lower bound ``min(0, r_min) / (1 - gamma)`` of every return
(terminal rows at 0), so the optimistic update never overshoots: Lauer & Riedmiller start
at 0 because their rewards are non-negative; with the costs of the tasks here (-1) a start
at 0 would stick above the true values.

The person being trained against (paper Sec. 4, SPEC section 8), per learner:

* ``habit``: a fixed table ``pi_d [X, H]`` (rows sum to 1 over the valid actions);
* ``eps-optimal``: eps-greedy on the *learned* ``q_h`` so far: the valid actions within
  1e-6 of the maximum (relative above 1, `eps_greedy_probs`) share ``1 - eps``, ``eps`` is
  spread evenly over all valid actions;
* ``adaptive`` (Eq. 3): ``pi_a = eta * pi_d + (1 - eta) * pi_e``, with ``eta`` estimated in
  a burn-in (Alg. 2). During the first ``burn_in`` episodes each episode draws its
  behaviour, habit with probability ``eta0`` (0.5: "we sample the behavior uniformly"),
  plays it for the whole episode, normalises the episode's discounted return (Eq. 4)::

      R_hat = (R - r_min / (1 - gamma)) / (r_max / (1 - gamma) - r_min / (1 - gamma))

  and moves that behaviour's score toward it, ``w <- w + lr * (R_hat - w)`` (scores start
  at 0). After the burn-in ``eta = exp(w_d) / (exp(w_d) + exp(w_e))`` (Eq. 5) is fixed and
  learning goes on against ``pi_a``. With ``burn_in = 0`` the person is ``pi_a`` with
  ``eta = eta0`` throughout (a known ``eta``).

Readings where the paper is loose: ``r_min``, ``r_max`` are the least and largest entries of
the reward table over non-terminal states and all joint actions; Eq. 4's bounds are those of
an infinite-horizon return, so ``R_hat`` lies in a narrow band in the middle of [0, 1] and
``eta`` stays within ``sigmoid(+-1)`` = [0.27, 0.73] whatever the burn-in: it moves toward
the behaviour with the higher return, but not far (0.488 and 0.502 on the tests' tiny task,
0.4998 on `recipe`). The burn-in episodes count
among ``num_episodes``. Alg. 2's "Update pi_s^h" is read as: the eps-optimal behaviour
always uses the current ``q_h``.

Exploration (the paper initialises both policies uniformly and does not say more): while
learning, the robot is eps-greedy on ``q_r`` with the same rule as the eps-optimal person
(valid actions within 1e-6 of the maximum share ``1 - eps_robot``, ``eps_robot`` spread
evenly over the valid actions), so at the start, when every value is tied, it is uniform.
The robot never tries an invalid action. After learning it acts greedily on ``q_r``
(`greedy_robot_actions`, ties to the lowest index).

What the optimistic update learns against a *stochastic* partner: ``q_r(s, a)`` becomes the
best outcome over the partner actions that were ever seen after ``a`` in ``s``, not their
expectation, so against a habit with several actions in its support the greedy robot plays
the best response to the most favourable habit action, which can be worse than the best
response to the habit. On `recipe`, against a habit that reaches for cup1 three times as
often as for cup2 or the spoon (the paper's Fig. 4-a), the best response waits at the start
(value 14.060) while the learned robot reaches for cup1 (13.575, 3.5% below; see
tests/test_q_learning.py). Against a deterministic habit the limit is the exact best response.

Episodes step in a `lax.while_loop` capped at ``T`` (the same steps as a `lax.scan` over the
cap with finished steps masked, about 3x faster); episodes are a `lax.scan`; learners a
`vmap`. benchmarks/bench_q_learning.py times it against NumPy.

Randomness, for replaying a learner (the tests do): learner ``i`` with key ``keys[i]`` plays
episode ``e`` with ``u = jax.random.uniform(jax.random.fold_in(keys[i], e), (2 * (T + 1),)).reshape(T + 1, 2)``;
step ``t`` samples the robot's action from ``u[t, 0]`` and the person's from ``u[t, 1]`` by
the inverse CDF, and ``u[T, 0] < eta0`` draws the burn-in behaviour.

Letters: X world states, R robot actions, H human actions, N learners, E episodes,
T the step cap of an episode.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError
from coadapt.tasks.robots import state_table_robot
from coadapt.tasks.simulate import RobotPolicy

HUMAN_MODELS = ("habit", "eps-optimal", "adaptive")
_HABIT, _EPS_OPTIMAL, _ADAPTIVE = 0, 1, 2
TIE_TOL = 1e-6  # actions within this of the maximum (relative above 1) count as greedy (SPEC section 8)

_TRACES = [0]  # times `_learn` was traced (tests check that a second call compiles nothing)


class QTask(NamedTuple):
    """A deterministic two-agent task as the learner's arrays (each may carry a leading ``[N]``).

    Attributes:
      next_state: int32 ``[X, R, H]`` the world state after the joint action.
      reward: float32 ``[X, R, H]`` the team's reward of the joint action.
      terminal: bool ``[X]`` absorbing states (an episode ends on reaching one).
      robot_valid: bool ``[X, R]`` the robot actions it may take (explore) in each state.
      human_valid: bool ``[X, H]`` the human actions the person may take.
      start_state: int32 ``[]`` where episodes start.
      discount: float32 ``[]`` gamma, in [0, 1).
      reward_range: float32 ``[2]`` ``(r_min, r_max)`` of Eq. 4 (and ``r_min`` for the
        tables' starting value).
    """

    next_state: jax.Array
    reward: jax.Array
    terminal: jax.Array
    robot_valid: jax.Array
    human_valid: jax.Array
    start_state: jax.Array
    discount: jax.Array
    reward_range: jax.Array


class QLearningResult(NamedTuple):
    """What `distributed_q_learning` returns, per learner.

    Attributes:
      q_robot: float32 ``[N, X, R]`` the robot's local table ``q_r``.
      q_human: float32 ``[N, X, H]`` the human's local table ``q_h``.
      eta: float32 ``[N]`` the weight on the habit in the person learned against: the
        burn-in estimate (Eq. 5) for ``adaptive`` (``eta0`` when ``burn_in = 0``), 1 for
        ``habit`` and 0 for ``eps-optimal``.
      returns: float32 ``[N, E]`` the discounted return of each training episode (the
        learning curve, the paper's Fig. 7 reads the same quantity with the greedy robot).
      scores: float32 ``[N, 2]`` the burn-in scores ``(w_d, w_e)`` (Eq. 4; 0 outside ``adaptive``).
    """

    q_robot: jax.Array
    q_human: jax.Array
    eta: jax.Array
    returns: jax.Array
    scores: jax.Array


class _Params(NamedTuple):
    model: jax.Array  # int32 [N]
    eps_human: jax.Array  # float32 [N]
    eps_robot: jax.Array  # float32 [N]
    burn_in: jax.Array  # int32 [N]
    eta0: jax.Array  # float32 [N]
    score_lr: jax.Array  # float32 [N]


def q_task(task, *, robot_valid=None, human_valid=None) -> QTask:
    """The learner's arrays of a `coadapt.tasks.Task`.

    The valid actions come from ``robot_valid`` / ``human_valid`` when given, else from the
    task's object tables (``task.objects.robot_valid`` / ``human_valid``, e.g. `recipe`), else
    from ``task.joint_valid``: an action is valid when some partner action makes it valid.

    Example:
      >>> from coadapt.tasks import get_task
      >>> g = q_task(get_task("table-carrying"))
      >>> g.robot_valid.shape, float(g.discount) > 0
      ((11, 2), True)
    """
    objects = getattr(task, "objects", None)
    joint = task.joint_valid
    if robot_valid is None:
        robot_valid = objects.robot_valid if objects is not None else joint.any(axis=2)
    if human_valid is None:
        human_valid = objects.human_valid if objects is not None else joint.any(axis=1)
    reward = np.asarray(task.reward, np.float64)
    terminal = np.asarray(task.terminal, bool)
    live = reward[~terminal] if (~terminal).any() else reward
    return QTask(
        next_state=jnp.asarray(task.next_state, jnp.int32),
        reward=jnp.asarray(reward, jnp.float32),
        terminal=jnp.asarray(terminal),
        robot_valid=jnp.asarray(robot_valid, bool),
        human_valid=jnp.asarray(human_valid, bool),
        start_state=jnp.asarray(task.start_state, jnp.int32),
        discount=jnp.asarray(task.discount, jnp.float32),
        reward_range=jnp.asarray([live.min(), live.max()], jnp.float32),
    )


@jax.jit
def distributed_q_update(q_r, q_h, x, a_r, a_h, r, x_next, terminal_next, discount):
    """One step of Eq. 1 for both agents, unbatched: each table rises to the target or stays.

    ``q_j(x, a_j) <- max(q_j(x, a_j), r + gamma * max_a q_j(x_next, a))``, the max taken as 0
    when ``terminal_next``. Both targets read the tables before the step.

    Args:
      q_r: float ``[X, R]`` the robot's table.
      q_h: float ``[X, H]`` the human's table.
      x, a_r, a_h: the state and the joint action taken.
      r: the team's reward.
      x_next: the state reached.
      terminal_next: whether ``x_next`` is terminal.
      discount: gamma.

    Returns:
      ``(q_r, q_h)`` after the step.

    Example:
      >>> q_r, q_h = np.zeros((2, 2)), np.zeros((2, 3))
      >>> q_r[1], q_h[1] = [4.0, 1.0], [0.0, 2.0, 0.0]
      >>> q_r, q_h = distributed_q_update(q_r, q_h, 0, 1, 2, 1.0, 1, False, 0.5)
      >>> np.asarray(q_r[0]).tolist(), np.asarray(q_h[0]).tolist()   # 1 + 0.5 * 4 and 1 + 0.5 * 2
      ([0.0, 3.0], [0.0, 0.0, 2.0])
      >>> q_r, q_h = distributed_q_update(q_r, q_h, 0, 1, 2, -5.0, 1, False, 0.5)   # lower: kept
      >>> float(q_r[0, 1]), float(q_h[0, 2])
      (3.0, 2.0)
    """
    q_r, q_h = jnp.asarray(q_r, jnp.float32), jnp.asarray(q_h, jnp.float32)
    cont = jnp.where(terminal_next, 0.0, discount)
    q_r = q_r.at[x, a_r].max(r + cont * q_r[x_next].max())
    q_h = q_h.at[x, a_h].max(r + cont * q_h[x_next].max())
    return q_r, q_h


def eps_greedy_probs(q, valid, eps) -> jax.Array:
    """float32 ``[..., A]``: eps-greedy over the valid actions, ties sharing the greedy mass.

    ``pi(a) = (1 - eps) [a greedy] / #greedy + eps [a valid] / #valid``, where the greedy
    actions are the valid ones within 1e-6 of the largest valid value ``m`` (the paper's
    eps-optimal person; here also the robot's exploration). Above ``|m| = 1`` the tolerance
    is relative, ``1e-6 |m|``: float32 values near 10 are 1 ulp ~ 1e-6 apart, and an absolute
    1e-6 would split exact ties that two paths of rounding reach differently. Rows without
    a valid action are all zero.

    Example:
      >>> p = eps_greedy_probs(np.array([1.0, 3.0, 3.0, 9.0]), np.array([True, True, True, False]), 0.3)
      >>> np.asarray(p, float).round(4).tolist()
      [0.1, 0.45, 0.45, 0.0]
    """
    q, valid = jnp.asarray(q, jnp.float32), jnp.asarray(valid, bool)
    best_value = jnp.max(jnp.where(valid, q, -jnp.inf), axis=-1, keepdims=True)
    best = valid & (q >= best_value - TIE_TOL * jnp.maximum(1.0, jnp.abs(best_value)))
    n_best = jnp.maximum(best.sum(axis=-1, keepdims=True), 1)
    n_valid = jnp.maximum(valid.sum(axis=-1, keepdims=True), 1)
    return (1.0 - eps) * best / n_best + eps * valid / n_valid


def greedy_robot_actions(q_robot, robot_valid) -> jax.Array:
    """int32 ``[..., X]``: the robot's greedy action in each state, ties to the lowest index.

    Invalid actions are never chosen where a valid one exists (a state without any valid
    action gets action 0).

    Example:
      >>> q = np.array([[1.0, 5.0, 5.0], [2.0, 2.0, 0.0]])
      >>> greedy_robot_actions(q, np.array([[True, False, True], [True, True, True]])).tolist()
      [2, 0]
    """
    q = jnp.where(jnp.asarray(robot_valid, bool), jnp.asarray(q_robot, jnp.float32), -jnp.inf)
    return jnp.argmax(q, axis=-1).astype(jnp.int32)


def q_learning_robot(q_robot, robot_valid) -> RobotPolicy:
    """A `coadapt.tasks.RobotPolicy` that acts greedily on one learner's ``q_robot [X, R]`` (stateless).

    Its table is a traced leaf: a new robot of the same shapes does not recompile
    `coadapt.tasks.rollout`.

    Example:
      >>> robot = q_learning_robot(np.array([[0.0, 1.0], [3.0, 2.0]]), np.ones((2, 2), bool))
      >>> int(robot.act(robot.init(None), 0, None)), int(robot.act(robot.init(None), 1, None))
      (1, 0)
    """
    q_robot = np.asarray(q_robot)
    if q_robot.ndim != 2 or np.shape(robot_valid) != q_robot.shape:
        raise InputError(f"q_learning_robot: q_robot [X, R] and robot_valid of the same shape expected, "
                         f"got {list(q_robot.shape)} and {list(np.shape(robot_valid))}")
    actions = greedy_robot_actions(q_robot, robot_valid)
    return state_table_robot(actions)


def _sample(probs, u):
    """The inverse-CDF draw of ``u`` in [0, 1) from ``probs [A]``; never an action of probability 0."""
    cdf = jnp.cumsum(probs)
    positive = probs > 0
    hit = positive & (cdf > u * cdf[-1])
    last_positive = probs.shape[0] - 1 - jnp.argmax(positive[::-1])
    return jnp.where(hit.any(), jnp.argmax(hit), last_positive).astype(jnp.int32)


def _learner(game: QTask, habit, key, p: _Params, num_episodes: int, max_steps: int):
    """One learner, unbatched: ``num_episodes`` episodes of Alg. 1 under Alg. 2's schedule."""
    num_x, num_r = game.robot_valid.shape
    num_h = game.human_valid.shape[1]
    gamma = game.discount
    r_min, r_max = game.reward_range[0], game.reward_range[1]
    lower = jnp.minimum(0.0, r_min) / (1.0 - gamma)
    q_r0 = jnp.where(game.terminal[:, None], 0.0, lower) * jnp.ones((num_x, num_r), jnp.float32)
    q_h0 = jnp.where(game.terminal[:, None], 0.0, lower) * jnp.ones((num_x, num_h), jnp.float32)
    lo, hi = r_min / (1.0 - gamma), r_max / (1.0 - gamma)
    span = jnp.where(hi > lo, hi - lo, 1.0)
    is_adaptive = p.model == _ADAPTIVE

    def episode(carry, inputs):
        q_r, q_h, w = carry
        e = inputs
        # a flat draw, reshaped: threefry of a multi-dimensional shape takes seconds longer to compile
        u = jax.random.uniform(jax.random.fold_in(key, e), (2 * (max_steps + 1),)).reshape(max_steps + 1, 2)
        burning = is_adaptive & (e < p.burn_in)
        use_habit = u[max_steps, 0] < p.eta0  # Bern(eta0): the burn-in behaviour of this episode
        eta_after = jnp.where(p.burn_in > 0, jax.nn.sigmoid(w[0] - w[1]), p.eta0)  # Eq. 5
        adaptive_weight = jnp.where(burning, use_habit.astype(jnp.float32), eta_after)
        weight = jnp.where(p.model == _HABIT, 1.0, jnp.where(p.model == _EPS_OPTIMAL, 0.0, adaptive_weight))

        def step(c):
            t, q_r, q_h, x, done, ret, disc = c
            u_t = u[t]
            a_r = _sample(eps_greedy_probs(q_r[x], game.robot_valid[x], p.eps_robot), u_t[0])
            pi_h = weight * habit[x] + (1.0 - weight) * eps_greedy_probs(q_h[x], game.human_valid[x], p.eps_human)
            a_h = _sample(pi_h, u_t[1])
            x_next, r = game.next_state[x, a_r, a_h], game.reward[x, a_r, a_h]
            live = ~done
            cont = jnp.where(game.terminal[x_next], 0.0, gamma)
            skip = jnp.where(live, 0.0, -jnp.inf)  # a finished episode's steps leave the tables alone
            q_r = q_r.at[x, a_r].max(r + cont * q_r[x_next].max() + skip)
            q_h = q_h.at[x, a_h].max(r + cont * q_h[x_next].max() + skip)
            ret = ret + jnp.where(live, disc * r, 0.0)
            x = jnp.where(live, x_next, x)
            return t + 1, q_r, q_h, x, done | game.terminal[x], ret, disc * gamma

        # steps until the goal or the cap (vmapped, until every learner's episode is done)
        x0 = game.start_state
        c0 = (jnp.int32(0), q_r, q_h, x0, game.terminal[x0], jnp.float32(0.0), jnp.float32(1.0))
        _, q_r, q_h, _, _, ret, _ = jax.lax.while_loop(lambda c: (c[0] < max_steps) & ~c[4], step, c0)
        r_hat = (ret - lo) / span  # Eq. 4
        which = jnp.where(use_habit, 0, 1)
        w = w.at[which].add(jnp.where(burning, p.score_lr * (r_hat - w[which]), 0.0))
        return (q_r, q_h, w), ret

    (q_r, q_h, w), returns = jax.lax.scan(episode, (q_r0, q_h0, jnp.zeros(2, jnp.float32)), jnp.arange(num_episodes))
    eta = jnp.where(p.model == _HABIT, 1.0, jnp.where(p.model == _EPS_OPTIMAL, 0.0,
                                                      jnp.where(p.burn_in > 0, jax.nn.sigmoid(w[0] - w[1]), p.eta0)))
    return QLearningResult(q_robot=q_r, q_human=q_h, eta=eta.astype(jnp.float32), returns=returns,
                           scores=jnp.where(is_adaptive, w, 0.0))


@partial(jax.jit, static_argnames=("num_episodes", "max_steps"))
def _learn(game: QTask, habit, keys, params: _Params, num_episodes: int, max_steps: int) -> QLearningResult:
    _TRACES[0] += 1
    run = partial(_learner, num_episodes=num_episodes, max_steps=max_steps)
    return jax.vmap(run)(game, habit, keys, params)


def distributed_q_learning(game: QTask, keys, *, habit_probs=None, human: str | Sequence[str] = "adaptive",
                           num_episodes: int = 1000, max_steps: int = 50, eps_human=0.1, eps_robot=0.1,
                           burn_in=None, eta0=0.5, score_lr=0.1) -> QLearningResult:
    """Train ``N`` independent learners by distributed Q-learning against a simulated person (jitted, vmapped).

    Each learner runs ``num_episodes`` episodes of Alg. 1 from ``game.start_state`` (at most
    ``max_steps`` steps each): both agents act at once, the robot eps-greedy on ``q_r``
    (``eps_robot``), the person by ``human``; both tables are updated by Eq. 1 (see the
    module docstring for the person models, the burn-in estimate of ``eta`` (Alg. 2,
    Eq. 4-5) and the readings taken). One compiled program serves every call with the same
    ``N``, sizes, ``num_episodes`` and ``max_steps``, whatever the arrays and options.

    Args:
      game: `QTask`; each leaf unbatched (shared) or with a leading ``[N]`` (one task per learner).
      keys: PRNG keys ``[N, 2]`` (or typed ``[N]``), one per learner; learner ``i``'s result
        depends only on ``keys[i]`` and its own task, habit and options.
      habit_probs: float ``[X, H]`` or ``[N, X, H]`` the habit ``pi_d``: in each non-terminal
        state non-negative, zero on invalid actions, summing to 1 (``None``: uniform over the
        valid actions, the paper's rule for states never seen).
      human: ``"habit"``, ``"eps-optimal"`` or ``"adaptive"``, or one per learner.
      num_episodes: E, episodes per learner (static).
      max_steps: T, the step cap of an episode (static).
      eps_human: the eps-optimal person's eps, in [0, 1] (scalar or ``[N]``).
      eps_robot: the robot's exploration eps while learning, in [0, 1] (scalar or ``[N]``).
      burn_in: episodes of the burn-in for ``adaptive`` (scalar or ``[N]``, in
        [0, num_episodes]; ``None``: ``num_episodes // 10``). Ignored by the other models.
      eta0: the burn-in's probability of the habit, and ``eta`` itself when ``burn_in = 0``.
      score_lr: Eq. 4's learning rate alpha, in (0, 1].

    Returns:
      `QLearningResult` with a leading ``[N]`` on every field.

    Raises:
      InputError: inconsistent shapes, a habit row that is not a distribution over the
        valid actions, eps or eta0 outside [0, 1], a discount outside [0, 1), an unknown
        human model, a non-terminal state without a valid action for an agent.

    Example:
      >>> from coadapt.tasks import Task
      >>> # one object, both can take it; a clash (both take) costs the robot's action
      >>> nxt = np.array([[[0, 1], [1, 1]], [[1, 1], [1, 1]]])     # [X, R, H], actions (wait, take)
      >>> rew = np.array([[[0.0, 11.0], [11.0, 10.0]], [[0.0, 0.0], [0.0, 0.0]]])
      >>> task = Task("one-object", ("T", "D"), ("wait", "take"), ("wait", "take"), (), nxt, rew,
      ...             np.array([False, True]), np.zeros((0, 2), int), np.zeros((0, 2), int), 0, -1, 0.9, 5)
      >>> keys = jax.random.split(jax.random.PRNGKey(0), 2)
      >>> out = distributed_q_learning(q_task(task), keys, human="eps-optimal", num_episodes=40, max_steps=5,
      ...                              eps_robot=1.0)                     # the robot explores uniformly
      >>> np.asarray(out.q_robot[:, 0]).round(3).tolist()              # max_h Q(s0, h, r)
      [[11.0, 11.0], [11.0, 11.0]]
      >>> out.returns.shape, np.asarray(out.eta).tolist()
      ((2, 40), [0.0, 0.0])
    """
    game = QTask(*(jnp.asarray(a) for a in game))
    keys = jnp.asarray(keys)
    typed = jnp.issubdtype(keys.dtype, jax.dtypes.prng_key)
    if typed:
        keys = jax.random.key_data(keys)
    if keys.ndim != 2 or keys.shape[1] != 2:
        raise InputError(f"distributed_q_learning: keys [N, 2] (or typed [N]) expected, got shape {list(keys.shape)}")
    num_n = keys.shape[0]
    num_episodes, max_steps = int(num_episodes), int(max_steps)
    if num_n < 1 or num_episodes < 1 or max_steps < 1:
        raise InputError(f"distributed_q_learning: at least one learner, episode and step expected, "
                         f"got N={num_n}, num_episodes={num_episodes}, max_steps={max_steps}")
    game = _check_game(game, num_n)
    habit = _check_habit(habit_probs, game, num_n)
    params = _check_params(num_n, human, eps_human, eps_robot, num_episodes // 10 if burn_in is None else burn_in,
                           eta0, score_lr, num_episodes)
    return _learn(game, habit, keys, params, num_episodes=num_episodes, max_steps=max_steps)


distributed_q_learning.jitted = _learn


def _per_learner(name, value, num_n, dtype, ndim=0):
    a = np.asarray(value)
    if a.ndim == ndim:
        a = np.broadcast_to(a, (num_n, *a.shape))
    if a.ndim != ndim + 1 or a.shape[0] != num_n:
        raise InputError(f"distributed_q_learning: {name} must be unbatched or have a leading [N={num_n}], "
                         f"got shape {list(np.shape(value))}")
    return np.asarray(a, dtype)


def _check_game(game: QTask, num_n: int) -> QTask:
    num_x, num_r, num_h = game.next_state.shape[-3:] if game.next_state.ndim >= 3 else (0, 0, 0)
    if not num_x:
        raise InputError(f"distributed_q_learning: next_state [X, R, H] expected, got {list(game.next_state.shape)}")
    shapes = dict(next_state=(num_x, num_r, num_h), reward=(num_x, num_r, num_h), terminal=(num_x,),
                  robot_valid=(num_x, num_r), human_valid=(num_x, num_h), start_state=(), discount=(),
                  reward_range=(2,))
    dtypes = dict(next_state=np.int32, reward=np.float32, terminal=bool, robot_valid=bool, human_valid=bool,
                  start_state=np.int32, discount=np.float32, reward_range=np.float32)
    arrays = {}
    for name, shape in shapes.items():
        a = np.asarray(getattr(game, name))
        if a.shape == shape:
            a = np.broadcast_to(a, (num_n, *shape))
        if a.shape != (num_n, *shape):
            raise InputError(f"distributed_q_learning: {name} of shape {list(shape)} or [N={num_n}, ...] expected, "
                             f"got {list(a.shape)}")
        arrays[name] = a
    nxt, rew, term = arrays["next_state"], arrays["reward"], arrays["terminal"].astype(bool)
    if (nxt < 0).any() or (nxt >= num_x).any() or not np.isfinite(rew).all():
        raise InputError("distributed_q_learning: next_state must index states and reward be finite")
    disc = arrays["discount"].astype(np.float64)
    if not ((disc >= 0) & (disc < 1)).all():
        raise InputError(f"distributed_q_learning: discount in [0, 1) expected (Eq. 4 divides by 1 - gamma), "
                         f"got {disc.min()}..{disc.max()}")
    start = arrays["start_state"]
    if (start < 0).any() or (start >= num_x).any():
        raise InputError(f"distributed_q_learning: start_state outside [0, {num_x})")
    for who in ("robot_valid", "human_valid"):
        stuck = ~term & ~arrays[who].astype(bool).any(axis=-1)
        if stuck.any():
            n, x = np.argwhere(stuck)[0]
            raise InputError(f"distributed_q_learning: state {x} (learner {n}) is not terminal but has no valid "
                             f"{who.split('_')[0]} action")
    rr = arrays["reward_range"]
    if not (np.isfinite(rr).all() and (rr[:, 0] <= rr[:, 1]).all()):
        raise InputError(f"distributed_q_learning: reward_range (r_min <= r_max, finite) expected, got {rr.tolist()}")
    return QTask(**{name: jnp.asarray(a, dtypes[name]) for name, a in arrays.items()})


def _check_habit(habit_probs, game: QTask, num_n: int):
    valid = np.asarray(game.human_valid)
    if habit_probs is None:
        return jnp.asarray(valid / np.maximum(valid.sum(axis=-1, keepdims=True), 1), jnp.float32)
    habit = np.asarray(habit_probs, np.float64)
    if habit.shape == valid.shape[1:]:
        habit = np.broadcast_to(habit, valid.shape)
    if habit.shape != valid.shape:
        raise InputError(f"distributed_q_learning: habit_probs [X, H] = {list(valid.shape[1:])} or [N, X, H] expected, "
                         f"got {list(np.shape(habit_probs))}")
    live = ~np.asarray(game.terminal)
    if not np.isfinite(habit).all() or (habit < 0).any():
        raise InputError("distributed_q_learning: habit_probs must be finite and non-negative")
    off = np.abs(np.where(valid, 0.0, habit)).max(axis=-1)
    total = np.where(valid, habit, 0.0).sum(axis=-1)
    bad = live & ((off > 1e-6) | (np.abs(total - 1.0) > 1e-5))
    if bad.any():
        n, x = np.argwhere(bad)[0]
        raise InputError(f"distributed_q_learning: habit_probs row of state {x} (learner {n}) must sum to 1 over the "
                         f"valid human actions and be 0 elsewhere (sum {total[n, x]:.6g}, "
                         f"mass on invalid {off[n, x]:.3g})")
    return jnp.asarray(habit, jnp.float32)


def _check_params(num_n, human, eps_human, eps_robot, burn_in, eta0, score_lr, num_episodes) -> _Params:
    names = [human] * num_n if isinstance(human, str) else list(human)
    if len(names) != num_n or any(name not in HUMAN_MODELS for name in names):
        raise InputError(f"distributed_q_learning: human must be one of {', '.join(HUMAN_MODELS)} or a list of "
                         f"{num_n} of them, got {human!r}")
    model = np.asarray([HUMAN_MODELS.index(name) for name in names], np.int32)
    eps_h = _per_learner("eps_human", eps_human, num_n, np.float64)
    eps_r = _per_learner("eps_robot", eps_robot, num_n, np.float64)
    eta = _per_learner("eta0", eta0, num_n, np.float64)
    lr = _per_learner("score_lr", score_lr, num_n, np.float64)
    burn = _per_learner("burn_in", burn_in, num_n, np.float64)
    for name, a in (("eps_human", eps_h), ("eps_robot", eps_r), ("eta0", eta)):
        if not ((a >= 0) & (a <= 1)).all():
            raise InputError(f"distributed_q_learning: {name} in [0, 1] expected, got {a.tolist()}")
    if not ((lr > 0) & (lr <= 1)).all():
        raise InputError(f"distributed_q_learning: score_lr in (0, 1] expected, got {lr.tolist()}")
    if not ((burn >= 0) & (burn <= num_episodes) & (burn == np.round(burn))).all():
        raise InputError(f"distributed_q_learning: burn_in a whole number in [0, num_episodes={num_episodes}] "
                         f"expected, got {burn.tolist()}")
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return _Params(model=jnp.asarray(model), eps_human=f32(eps_h), eps_robot=f32(eps_r),
                   burn_in=jnp.asarray(burn, jnp.int32), eta0=f32(eta), score_lr=f32(lr))
