"""Distributed Q-learning (Koppula et al. Sec. 3.1, 4): Eq. 1 by hand, Alg. 1 replayed step by step
in NumPy, the max-invariant (Eq. 2) against a brute-force joint value iteration, the best response
to a habit (exact for a deterministic one, the optimistic limit for a stochastic one), the burn-in
estimate of eta (Eq. 4-5), batch independence, no recompilation, input errors, and the robot in the
simulator. Brute force runs in float64 NumPy; the learner in float32 (atol 1e-4).

The tiny task: objects A (both can take it) and B (only the human can), state ``x = a + 2 b``
(1 = taken), goal ``x = 3``; robot actions (take_A, wait), human actions (take_A, take_B, wait);
reward +1 per applied take, -1 per invalid or overridden one (the robot's take_A while the
human takes A: a conflict, the human's applies), +10 on reaching the goal; discount 0.9.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.errors import InputError
from coadapt.robots import q_learning as ql
from coadapt.robots.q_learning import (QLearningResult, distributed_q_learning, distributed_q_update, eps_greedy_probs,
                                       greedy_robot_actions, q_learning_robot, q_task)
from coadapt.tasks import HumanPolicy, Task, get_task, rollout, task_arrays

ATOL = 1e-4
# one program per task for most tests (compilation dominates this file's time)
TINY_SIZES = dict(num_episodes=400, max_steps=20)
RECIPE_SIZES = dict(num_episodes=3000, max_steps=60)


# ---------------------------------------------------------------- tasks and brute force


def tiny_task(discount=0.9) -> Task:
    nxt = np.zeros((4, 2, 3), np.int32)
    rew = np.zeros((4, 2, 3))
    for x in range(4):
        a, b = x & 1, x >> 1
        for r in range(2):
            for h in range(3):
                na, nb, reward = a, b, 0.0
                if h == 0:
                    na, reward = (1, reward + 1) if a == 0 else (a, reward - 1)
                elif h == 1:
                    nb, reward = (1, reward + 1) if b == 0 else (b, reward - 1)
                if r == 0:
                    if a == 0 and h != 0:
                        na, reward = 1, reward + 1
                    else:
                        reward -= 1  # invalid (A taken) or overridden (the human takes A)
                if x != 3 and na and nb:
                    reward += 10
                nxt[x, r, h], rew[x, r, h] = na + 2 * nb, reward
    rew[3] = 0.0
    human_valid = np.array([[x & 1 == 0, x >> 1 == 0, True] for x in range(4)])
    return Task("tiny", ("00", "A0", "0B", "AB"), ("take_A", "wait"), ("take_A", "take_B", "wait"), (), nxt, rew,
                np.array([False, False, False, True]), np.zeros((0, 4), int), np.zeros((0, 4), int), 0, -1, discount,
                20, valid=np.broadcast_to(human_valid[:, None, :], (4, 2, 3)).copy())


TINY = tiny_task()
TINY_ROBOT_VALID = np.array([[x & 1 == 0, True] for x in range(4)])
TINY_GAME = q_task(TINY, robot_valid=TINY_ROBOT_VALID)


def valid_tables(task):
    g = q_task(task, robot_valid=TINY_ROBOT_VALID) if task is TINY else q_task(task)
    return np.asarray(g.robot_valid), np.asarray(g.human_valid)


def reachable(task, robot_valid, human_valid):
    """bool [X]: states reachable from the start under valid joint actions."""
    seen = np.zeros(task.num_states, bool)
    todo = [task.start_state]
    seen[task.start_state] = True
    while todo:
        x = todo.pop()
        if task.terminal[x]:
            continue
        for r in np.flatnonzero(robot_valid[x]):
            for h in np.flatnonzero(human_valid[x]):
                y = int(task.next_state[x, r, h])
                if not seen[y]:
                    seen[y] = True
                    todo.append(y)
    return seen


def joint_q(task, robot_valid, human_valid, human_support=None):
    """float64 [X, R, H]: Q(s, r, h) = R + gamma V(s'), V = max over valid joint actions (terminals 0).

    With ``human_support`` [X, H] the human's actions are restricted to it (the optimistic
    limit against a stochastic partner: the best of the actions it ever takes).
    """
    allowed = robot_valid[:, :, None] & (human_valid if human_support is None else human_support)[:, None, :]
    v = np.zeros(task.num_states)
    for _ in range(5000):
        q = task.reward + task.discount * np.where(task.terminal, 0.0, v)[task.next_state]
        v_new = np.where(task.terminal, 0.0, np.where(allowed, q, -np.inf).max(axis=(1, 2)))
        if np.abs(v_new - v).max() < 1e-13:
            break
        v = v_new
    return np.where(allowed, q, -np.inf)


def best_response(task, robot_valid, habit):
    """(V [X], Q [X, R]) of the robot's MDP with the person folded in: V = max_r sum_h pi(h|s) [R + gamma V(s')]."""
    v = np.zeros(task.num_states)
    for _ in range(5000):
        backup = task.reward + task.discount * np.where(task.terminal, 0.0, v)[task.next_state]
        q = (habit[:, None, :] * backup).sum(-1)
        v_new = np.where(task.terminal, 0.0, np.where(robot_valid, q, -np.inf).max(axis=1))
        if np.abs(v_new - v).max() < 1e-13:
            break
        v = v_new
    return v, q


def policy_value(task, actions, habit):
    """float64 [X]: the value of the robot playing ``actions [X]`` with the habit (policy evaluation)."""
    num_x = task.num_states
    p = np.zeros((num_x, num_x))
    r = np.zeros(num_x)
    for x in range(num_x):
        if task.terminal[x]:
            continue
        for h in range(len(task.human_actions)):
            p[x, task.next_state[x, actions[x], h]] += habit[x, h]
            r[x] += habit[x, h] * task.reward[x, actions[x], h]
    p[:, task.terminal] = 0.0
    return np.linalg.solve(np.eye(num_x) - task.discount * p, r)


def first_valid_habit(human_valid, order):
    """A deterministic habit: the first valid action in ``order``."""
    habit = np.zeros(human_valid.shape)
    for x in range(len(habit)):
        first = [h for h in order if human_valid[x, h]]
        if first:
            habit[x, first[0]] = 1.0
    return habit


def normalise(weights, human_valid):
    w = np.where(human_valid, weights, 0.0)
    total = w.sum(axis=1, keepdims=True)
    return np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)


TINY_DETERMINISTIC = first_valid_habit(TINY_GAME.human_valid, [0, 1, 2])  # A, then B, then wait
# at the start mostly A (the robot's take_A then clashes), after that B; with B taken, A or wait
TINY_STOCHASTIC = normalise(np.array([[0.8, 0.2, 0.0], [0.0, 1.0, 0.0], [0.5, 0.0, 0.5], [0.0, 0.0, 1.0]]),
                            np.asarray(TINY_GAME.human_valid))


def keys(n, seed=0):
    return jax.random.split(jax.random.PRNGKey(seed), n)


# ---------------------------------------------------------------- the update and its helpers


def test_one_update_by_hand():
    q_r = np.array([[0.0, 0.0], [4.0, 1.0], [7.0, 7.0]])
    q_h = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [9.0, 9.0, 9.0]])
    new_r, new_h = distributed_q_update(q_r, q_h, 0, 1, 2, 1.0, 1, False, 0.5)
    np.testing.assert_allclose(new_r, [[0.0, 3.0], [4.0, 1.0], [7.0, 7.0]])  # 1 + 0.5 * max(4, 1)
    np.testing.assert_allclose(new_h, [[0.0, 0.0, 2.0], [0.0, 2.0, 0.0], [9.0, 9.0, 9.0]])  # 1 + 0.5 * 2
    # a terminal successor is worth 0, whatever its row holds; a lower target leaves the entry
    new_r, new_h = distributed_q_update(new_r, new_h, 0, 0, 2, 2.5, 2, True, 0.5)
    np.testing.assert_allclose(new_r[0], [2.5, 3.0])
    np.testing.assert_allclose(new_h[0], [0.0, 0.0, 2.5])
    # a self-loop reads the table before the step
    loop_r, loop_h = distributed_q_update(np.array([[1.0, 2.0]]), np.array([[3.0]]), 0, 0, 0, 1.0, 0, False, 0.5)
    np.testing.assert_allclose(loop_r, [[2.0, 2.0]])
    np.testing.assert_allclose(loop_h, [[3.0]])


def test_eps_greedy_probs_and_greedy_actions():
    q = np.array([[1.0, 3.0, 3.0, 9.0], [5.0, 5.0 + 5e-7, 0.0, 0.0], [20.0, 20.0 + 5e-5, 0.0, 0.0]])
    valid = np.array([[True, True, True, False], [True, True, False, False], [True, True, True, True]])
    p = np.asarray(eps_greedy_probs(q, valid, 0.3), float)
    np.testing.assert_allclose(p[0], [0.1, 0.45, 0.45, 0.0], atol=1e-7)  # the invalid 9 is not greedy
    np.testing.assert_allclose(p[1], [0.5, 0.5, 0.0, 0.0], atol=1e-7)  # within 1e-6 * 5: tied
    np.testing.assert_allclose(p[2], [0.075, 0.775, 0.075, 0.075], atol=1e-6)  # 5e-5 > 1e-6 * 20: not tied
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(greedy_robot_actions(q, valid), [1, 1, 1])
    tied = greedy_robot_actions(np.array([[2.0, 2.0, 1.0]]), np.array([[False, True, True]]))
    np.testing.assert_array_equal(tied, [1])


# ---------------------------------------------------------------- Alg. 1 replayed in NumPy


def numpy_replay(game, habit, key, model, num_episodes, max_steps, eps_human, eps_robot, burn_in, eta0, lr):
    """One learner in float32 NumPy with the kernel's uniforms (module docstring): (q_r, q_h, returns, w)."""
    nxt, rew, term = np.asarray(game.next_state), np.asarray(game.reward), np.asarray(game.terminal)
    rv, hv = np.asarray(game.robot_valid), np.asarray(game.human_valid)
    gamma = np.float32(game.discount)
    r_min, r_max = (float(v) for v in game.reward_range)
    lower = np.float32(min(0.0, r_min) / (1 - gamma))
    q_r = np.where(term[:, None], 0.0, lower) * np.ones(rv.shape, np.float32)
    q_h = np.where(term[:, None], 0.0, lower) * np.ones(hv.shape, np.float32)
    w = np.zeros(2)
    returns = []

    def eps_greedy(q, valid, eps):
        m = q[valid].max()
        best = valid & (q >= m - 1e-6 * max(1.0, abs(m)))
        return (1 - eps) * best / best.sum() + eps * valid / valid.sum()

    def draw(p, u):
        cdf = np.cumsum(p.astype(np.float32))
        return int(np.flatnonzero((p > 0) & (cdf > u * cdf[-1]))[0])

    draws = jax.vmap(lambda e: jax.random.uniform(jax.random.fold_in(key, e), (2 * (max_steps + 1),)))
    uniforms = np.asarray(draws(jnp.arange(num_episodes))).reshape(num_episodes, max_steps + 1, 2)
    for e in range(num_episodes):
        u = uniforms[e]
        burning = model == "adaptive" and e < burn_in
        use_habit = u[max_steps, 0] < eta0
        eta = 1 / (1 + np.exp(w[1] - w[0])) if burn_in > 0 else eta0
        weight = {"habit": 1.0, "eps-optimal": 0.0}.get(model, float(use_habit) if burning else eta)
        x, ret = int(game.start_state), 0.0
        for t in range(max_steps):
            if term[x]:
                break
            a_r = draw(eps_greedy(q_r[x], rv[x], eps_robot), u[t, 0])
            a_h = draw(weight * habit[x] + (1 - weight) * eps_greedy(q_h[x], hv[x], eps_human), u[t, 1])
            y, r = nxt[x, a_r, a_h], rew[x, a_r, a_h]
            cont = 0.0 if term[y] else gamma
            target_r, target_h = r + cont * q_r[y].max(), r + cont * q_h[y].max()
            q_r[x, a_r] = max(q_r[x, a_r], target_r)
            q_h[x, a_h] = max(q_h[x, a_h], target_h)
            ret += gamma ** t * r
            x = int(y)
        if burning:
            i = 0 if use_habit else 1
            r_hat = (ret - r_min / (1 - gamma)) / (r_max / (1 - gamma) - r_min / (1 - gamma))
            w[i] += lr * (r_hat - w[i])
        returns.append(ret)
    return q_r, q_h, np.array(returns), w


@pytest.mark.parametrize("model", ["habit", "eps-optimal", "adaptive"])
def test_the_kernel_is_alg1_step_by_step(model):
    n, num_e, num_t = 2, TINY_SIZES["num_episodes"], TINY_SIZES["max_steps"]
    k = keys(n, seed=3)
    out = distributed_q_learning(TINY_GAME, k, habit_probs=TINY_STOCHASTIC, human=model, eps_human=0.2, eps_robot=0.3,
                                 burn_in=20, eta0=0.5, score_lr=0.2, **TINY_SIZES)
    for i in range(n):
        q_r, q_h, ret, w = numpy_replay(TINY_GAME, TINY_STOCHASTIC, k[i], model, num_e, num_t, 0.2, 0.3, 20, 0.5, 0.2)
        np.testing.assert_allclose(out.q_robot[i], q_r, atol=1e-5)
        np.testing.assert_allclose(out.q_human[i], q_h, atol=1e-5)
        np.testing.assert_allclose(out.returns[i], ret, atol=1e-4)
        if model == "adaptive":
            np.testing.assert_allclose(out.scores[i], w, atol=1e-6)
            np.testing.assert_allclose(out.eta[i], 1 / (1 + np.exp(w[1] - w[0])), atol=1e-6)


# ---------------------------------------------------------------- Eq. 2 against brute force


@pytest.mark.parametrize("name", ["tiny", "recipe"])
def test_local_tables_are_the_max_projections_of_the_joint_q(name):
    task = TINY if name == "tiny" else get_task("recipe")
    game = TINY_GAME if name == "tiny" else q_task(task)
    rv, hv = np.asarray(game.robot_valid), np.asarray(game.human_valid)
    # both explore uniformly over their valid actions: every valid joint action is tried
    out = distributed_q_learning(game, keys(2), human="eps-optimal", eps_human=1.0, eps_robot=1.0,
                                 **(TINY_SIZES if name == "tiny" else RECIPE_SIZES))
    q = joint_q(task, rv, hv)
    proj_r, proj_h = q.max(axis=2), q.max(axis=1)
    live = reachable(task, rv, hv) & ~task.terminal
    for i in range(2):
        q_r, q_h = np.asarray(out.q_robot[i], float), np.asarray(out.q_human[i], float)
        np.testing.assert_allclose(q_r[live][rv[live]], proj_r[live][rv[live]], atol=ATOL)
        np.testing.assert_allclose(q_h[live][hv[live]], proj_h[live][hv[live]], atol=ATOL)
        # never tried: the invalid actions stay at the lower bound min(0, r_min) / (1 - gamma)
        lower = min(0.0, float(game.reward_range[0])) / (1 - task.discount)
        np.testing.assert_allclose(q_r[~rv & ~task.terminal[:, None]], lower, atol=ATOL)
        np.testing.assert_allclose(q_h[~hv & ~task.terminal[:, None]], lower, atol=ATOL)


def test_a_start_at_zero_would_overshoot_with_costs():
    """The reason the tables start at the lower bound: a state whose every action costs."""
    task = tiny_task()
    reward = task.reward.copy()
    reward[:3] -= 20.0  # every step of the task now costs
    task = task._replace(reward=reward)
    game = q_task(task, robot_valid=TINY_ROBOT_VALID)
    out = distributed_q_learning(game, keys(2), human="eps-optimal", eps_human=1.0, eps_robot=1.0, **TINY_SIZES)
    q = joint_q(task, TINY_ROBOT_VALID, np.asarray(game.human_valid))
    assert q.max(axis=2)[0].max() < -5.0  # the true values are negative; a start at 0 could never fall to them
    np.testing.assert_allclose(out.q_robot[0, 0], q.max(axis=2)[0], atol=ATOL)


# ---------------------------------------------------------------- best response to a habit


@pytest.mark.parametrize("name", ["tiny", "recipe"])
def test_against_a_deterministic_habit_the_greedy_robot_is_the_exact_best_response(name):
    task = TINY if name == "tiny" else get_task("recipe")
    game = TINY_GAME if name == "tiny" else q_task(task)
    rv, hv = np.asarray(game.robot_valid), np.asarray(game.human_valid)
    # recipe: cup1 first, then cup2, then the spoon (the person alone, as in the paper's Fig. 4-a)
    habit = TINY_DETERMINISTIC if name == "tiny" else first_valid_habit(hv, [0, 2, 1, 3, 4, 5, 6])
    v_br, q_br = best_response(task, rv, habit)
    out = distributed_q_learning(game, keys(2), habit_probs=habit, human="habit", eps_robot=0.5,
                                 **(TINY_SIZES if name == "tiny" else RECIPE_SIZES))
    # every state the habit and any valid robot action reach
    live = reachable(task, rv, habit > 0) & ~task.terminal
    for i in range(2):
        q_r = np.asarray(out.q_robot[i], float)
        np.testing.assert_allclose(q_r[live][rv[live]], q_br[live][rv[live]], atol=ATOL)  # q_r is the robot MDP's Q*
        actions = np.asarray(greedy_robot_actions(out.q_robot[i], rv))
        value = policy_value(task, actions, habit)[task.start_state]
        np.testing.assert_allclose(value, v_br[task.start_state], atol=ATOL)
    assert float(out.eta[0]) == 1.0


@pytest.mark.parametrize("name", ["tiny", "recipe"])
def test_against_a_stochastic_habit_the_update_learns_the_optimistic_limit_not_the_best_response(name):
    """Measured, and asserted as it holds: q_r -> max over the habit's support of the joint Q on
    that support (the partner is assumed to pick its best seen action), so the greedy robot is
    the best response to the habit's most favourable actions.

    Tiny task: the best response waits at the start (value 10.81); the optimistic robot takes
    A, which clashes with the habit's 80% (10.32): 0.49 below. Recipe with a habit that reaches
    for cup1 three times as often as for cup2 or the spoon (Fig. 4-a) and then picks uniformly
    among the useful actions: the best response waits at the start (14.060, the paper's
    Fig. 4-a robot), the optimistic robot reaches for cup1, counting on the person taking the
    spoon (13.575, 0.485 or 3.5% below; a robot that always waits gets 13.036). Asserted: the
    tables are the optimistic limit (atol 1e-4), the tiny task's two values, a gap > 0.05.
    """
    task = TINY if name == "tiny" else get_task("recipe")
    game = TINY_GAME if name == "tiny" else q_task(task)
    rv, hv = np.asarray(game.robot_valid), np.asarray(game.human_valid)
    habit = TINY_STOCHASTIC if name == "tiny" else recipe_habit(task, hv)
    support = habit > 0
    v_br, _ = best_response(task, rv, habit)
    q_opt = joint_q(task, rv, hv, human_support=support)
    # the robot explores uniformly while learning (the limit does not depend on it; coverage does)
    out = distributed_q_learning(game, keys(2), habit_probs=habit, human="habit", eps_robot=1.0,
                                 **(TINY_SIZES if name == "tiny" else RECIPE_SIZES))
    live = reachable(task, rv, support) & ~task.terminal
    start = task.start_state
    for i in range(2):
        q_r = np.asarray(out.q_robot[i], float)
        np.testing.assert_allclose(q_r[live][rv[live]], q_opt.max(axis=2)[live][rv[live]], atol=ATOL)
        actions = np.asarray(greedy_robot_actions(out.q_robot[i], rv))
        value = policy_value(task, actions, habit)[start]
        gap = v_br[start] - value
        assert gap > 0.05, f"{name}: best response {v_br[start]:.4f}, learned greedy robot {value:.4f}"
        if name == "tiny":
            np.testing.assert_allclose([v_br[start], value], [10.81, 10.32], atol=1e-4)


def recipe_habit(task, human_valid):
    """Fig. 4-a's person: cup1 three times as often as cup2 at first; otherwise uniform over the useful actions."""
    names = list(task.human_actions)
    weights = np.where(human_valid, 1.0, 0.0)
    useful = human_valid[:, :names.index("wait")].any(axis=1)
    weights[useful, names.index("wait")] = 0.0  # waits only when nothing else is valid
    weights[:, names.index("reach_cup1")] *= 3.0
    return normalise(weights, human_valid)


# ---------------------------------------------------------------- the burn-in estimate of eta


def test_burn_in_eta_moves_toward_the_behaviour_with_the_higher_return():
    n, burn = 2, 300
    rv, hv = np.asarray(TINY_GAME.robot_valid), np.asarray(TINY_GAME.human_valid)
    lazy = normalise(np.array([[0.05, 0.05, 0.9]] * 4), hv)  # mostly waits: worse than eps-optimal
    expert = first_valid_habit(hv, [1, 0, 2])  # B first, leaving A to the robot: the team optimum
    common = dict(human="adaptive", burn_in=burn, eps_robot=0.2, score_lr=0.05, **TINY_SIZES)
    low = distributed_q_learning(TINY_GAME, keys(n, 1), habit_probs=lazy, eps_human=0.1, **common)
    high = distributed_q_learning(TINY_GAME, keys(n, 2), habit_probs=expert, eps_human=0.9, **common)
    assert (np.asarray(low.eta) < 0.5).all() and (np.asarray(high.eta) > 0.5).all(), (low.eta, high.eta)
    assert (low.scores[:, 0] < low.scores[:, 1]).all() and (high.scores[:, 0] > high.scores[:, 1]).all()
    # Eq. 4's bounds are an infinite horizon's: eta stays within sigmoid(+-1) of 0.5
    assert (np.abs(np.asarray(low.eta) - 0.5) < 0.24).all() and (np.abs(np.asarray(high.eta) - 0.5) < 0.24).all()
    # Eq. 5 from the scores, and the burn-in is only one part of the returns
    np.testing.assert_allclose(high.eta, jax.nn.sigmoid(high.scores[:, 0] - high.scores[:, 1]), atol=1e-6)
    # burn_in = 0: a known eta
    fixed = distributed_q_learning(TINY_GAME, keys(n, 2), habit_probs=expert, eps_human=0.9,
                                   **{**common, "burn_in": 0}, eta0=0.3)
    np.testing.assert_allclose(fixed.eta, 0.3, atol=1e-7)
    np.testing.assert_array_equal(fixed.scores, 0.0)


# ---------------------------------------------------------------- vectorisation


def test_learners_do_not_interfere():
    """Learner i's result is a function of its own key, task, habit and options only."""
    k = keys(2, seed=5)
    reward_b = np.asarray(TINY_GAME.reward).copy()
    reward_b[0, 1, 2] = 0.5  # learner 1 plays a variant in which waiting together pays
    games = ql.QTask(*(np.stack([np.asarray(a)] * 2) for a in TINY_GAME))
    games = games._replace(reward=np.stack([TINY_GAME.reward, reward_b]))
    habits = np.stack([TINY_STOCHASTIC, TINY_DETERMINISTIC])
    options = dict(human=["adaptive", "habit"], eps_human=[0.1, 0.2], eps_robot=[0.3, 0.2], burn_in=[10, 0],
                   eta0=[0.5, 0.2])
    together = distributed_q_learning(games, k, habit_probs=habits, **TINY_SIZES, **options)
    for i in range(2):
        game_i = ql.QTask(*(np.asarray(a)[i:i + 1] for a in games))
        alone = distributed_q_learning(game_i, k[i:i + 1], habit_probs=habits[i:i + 1], **TINY_SIZES,
                                       **{name: value[i:i + 1] for name, value in options.items()})
        for field in QLearningResult._fields:
            np.testing.assert_array_equal(getattr(together, field)[i], getattr(alone, field)[0], err_msg=field)
    assert not np.array_equal(together.q_robot[0], together.q_robot[1])


def test_a_second_call_with_new_arrays_compiles_nothing():
    distributed_q_learning(TINY_GAME, keys(2, 1), habit_probs=TINY_STOCHASTIC, human="adaptive", **TINY_SIZES)
    traces, size = ql._TRACES[0], ql._learn._cache_size()
    other = TINY_GAME._replace(reward=np.asarray(TINY_GAME.reward) * 2.0, start_state=np.int32(2))
    out = distributed_q_learning(other, keys(2, 2), habit_probs=np.stack([TINY_DETERMINISTIC] * 2),
                                 human=["habit", "eps-optimal"], eps_human=0.5, eps_robot=[0.1, 0.4], burn_in=7,
                                 eta0=0.9, score_lr=0.5, **TINY_SIZES)
    assert (ql._TRACES[0], ql._learn._cache_size()) == (traces, size)
    assert out.returns.shape == (2, TINY_SIZES["num_episodes"]) and np.isfinite(np.asarray(out.returns)).all()


# ---------------------------------------------------------------- recipe and the simulator


def test_recipe_all_three_people_in_one_call_learn():
    task = get_task("recipe")
    game = q_task(task)
    hv = np.asarray(game.human_valid)
    habit = recipe_habit(task, hv)
    people = ["habit", "eps-optimal", "adaptive"]
    out = distributed_q_learning(game, keys(3, 7), habit_probs=habit, human=people, eps_robot=0.2, burn_in=300,
                                 **RECIPE_SIZES)
    returns = np.asarray(out.returns)
    assert out.q_robot.shape == (3, task.num_states, len(task.robot_actions))
    assert out.q_human.shape == (3, task.num_states, len(task.human_actions))
    assert (returns[:, -200:].mean(axis=1) > returns[:, :100].mean(axis=1)).all()  # the learning curve rises
    eta = np.asarray(out.eta)
    np.testing.assert_array_equal(eta[:2], [1.0, 0.0])
    assert 0.27 < eta[2] < 0.73
    # the greedy robot never picks an invalid action
    rv = np.asarray(game.robot_valid)
    actions = np.asarray(greedy_robot_actions(out.q_robot, rv))
    assert rv[np.arange(task.num_states)[None, :], actions].all()


def _habit_probs(habit, params, state, x):
    return habit[x]


def _nothing(*args):
    return jnp.zeros((), jnp.int32)


def test_the_robot_plays_in_the_simulator_and_earns_its_value():
    task = get_task("recipe")
    game = q_task(task)
    rv, hv = np.asarray(game.robot_valid), np.asarray(game.human_valid)
    habit = first_valid_habit(hv, [0, 2, 1, 3, 4, 5, 6])
    out = distributed_q_learning(game, keys(2), habit_probs=habit, human="habit", eps_robot=0.5, **RECIPE_SIZES)
    robot = q_learning_robot(out.q_robot[0], rv)
    partial = jax.tree_util.Partial
    person = HumanPolicy(init=partial(_nothing), probs=partial(_habit_probs, jnp.asarray(habit)),
                         update=partial(_nothing))
    played = rollout(task_arrays(task), robot, person, jnp.zeros((1,)), jax.random.PRNGKey(0), 1, 40)
    v_br, _ = best_response(task, rv, habit)
    np.testing.assert_allclose(played.discounted_return[0, 0], v_br[task.start_state], atol=ATOL)
    assert bool(task.terminal[int(played.final_state[0, 0])])
    with pytest.raises(InputError, match="q_robot"):
        q_learning_robot(out.q_robot, rv)


# ---------------------------------------------------------------- input errors


@pytest.mark.parametrize("change, message", [
    (dict(habit_probs=np.full((4, 3), 1 / 3)), "sum to 1 over the valid"),  # mass on take_A once A is taken
    (dict(habit_probs=np.full((4, 2), 0.5)), "habit_probs"),
    (dict(habit_probs=np.array([[0.5, 0.6, 0.0]] * 4)), "habit_probs"),
    (dict(eps_human=1.5), "eps_human in"),
    (dict(eps_robot=-0.1), "eps_robot in"),
    (dict(eta0=2.0), "eta0 in"),
    (dict(score_lr=0.0), "score_lr"),
    (dict(burn_in=51), "burn_in"),
    (dict(human="optimal"), "human must be"),
    (dict(human=["habit", "adaptive", "habit"]), "human must be"),
    (dict(eps_robot=[0.1, 0.2, 0.3]), "eps_robot"),
    (dict(num_episodes=0), "at least one"),
])
def test_bad_input_is_an_input_error(change, message):
    kwargs = dict(habit_probs=TINY_STOCHASTIC, human="adaptive", num_episodes=50, max_steps=20)
    with pytest.raises(InputError, match=message):
        distributed_q_learning(TINY_GAME, keys(2), **{**kwargs, **change})


def test_bad_tasks_and_keys_are_input_errors():
    with pytest.raises(InputError, match="keys"):
        distributed_q_learning(TINY_GAME, jax.random.PRNGKey(0), num_episodes=5)
    with pytest.raises(InputError, match="discount"):
        distributed_q_learning(TINY_GAME._replace(discount=np.float32(1.0)), keys(2), num_episodes=5)
    with pytest.raises(InputError, match="no valid robot action"):
        distributed_q_learning(TINY_GAME._replace(robot_valid=np.zeros((4, 2), bool)), keys(2), num_episodes=5)
    with pytest.raises(InputError, match="reward of shape"):
        distributed_q_learning(TINY_GAME._replace(reward=np.zeros((4, 2, 2))), keys(2), num_episodes=5)
    with pytest.raises(InputError, match="next_state must index"):
        outside = TINY_GAME._replace(next_state=np.asarray(TINY_GAME.next_state) + 4)
        distributed_q_learning(outside, keys(2), num_episodes=5)
