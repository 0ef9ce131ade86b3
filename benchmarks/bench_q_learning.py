"""Benchmark distributed Q-learning (`coadapt.robots.q_learning`); every figure is measured in this one run.

Trains N learners x E episodes (default 20 x 5,000, at most 60 steps each) on the task
`recipe` against the adaptive person (burn-in 500 episodes, eps 0.1 for the robot and the
person; the habit reaches for cup1 three times as often as for cup2 or the spoon, as in the
paper's Fig. 4-a) and prints:

* the jitted, vmapped `distributed_q_learning`: the first call (with compilation) and the
  second (compiled);
* a plain NumPy implementation of the same algorithm in this process (`numpy_learn`: the
  same person models, exploration, Eq. 1 updates, burn-in and Eq. 4-5, vectorised over the
  N learners with loops over episodes and steps; its own random stream), and the ratio;
* the mean discounted return of the last 500 episodes and the mean eta of each, as a check
  that the two learn alike (their random numbers differ, so they agree only statistically).

Run: ``python benchmarks/bench_q_learning.py [--learners N] [--episodes E]`` (CPU unless
``JAX_PLATFORMS`` says otherwise); about 20 s at the defaults on two cores.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from coadapt.robots.q_learning import distributed_q_learning, q_task
from coadapt.tasks import get_task


def fig4a_habit(task, human_valid):
    """The habit: cup1 three times as often as cup2 or the spoon at first, then uniform over the useful actions."""
    names = list(task.human_actions)
    w = np.where(human_valid, 1.0, 0.0)
    useful = human_valid[:, :names.index("wait")].any(axis=1)
    w[useful, names.index("wait")] = 0.0
    w[:, names.index("reach_cup1")] *= 3.0
    total = w.sum(axis=1, keepdims=True)
    return np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)


def _eps_greedy(q, valid, eps):
    """[N, A] eps-greedy rows (ties within 1e-6, relative above 1, share 1 - eps)."""
    m = np.where(valid, q, -np.inf).max(axis=1, keepdims=True)
    best = valid & (q >= m - 1e-6 * np.maximum(1.0, np.abs(m)))
    n_best = np.maximum(best.sum(axis=1, keepdims=True), 1)
    n_valid = np.maximum(valid.sum(axis=1, keepdims=True), 1)
    return (1 - eps) * best / n_best + eps * valid / n_valid


def _draw(p, u):
    """[N] inverse-CDF draws of the rows of p [N, A] (never an action of probability 0)."""
    cdf = np.cumsum(p, axis=1)
    hit = (p > 0) & (cdf > (u * cdf[:, -1])[:, None])
    return hit.argmax(axis=1)


def numpy_learn(game, habit, rng, num_learners, num_episodes, max_steps, eps_human, eps_robot, burn_in, eta0, lr):
    """Distributed Q-learning against the adaptive person in NumPy, the N learners side by side.

    Returns ``(q_r [N, X, R], q_h [N, X, H], eta [N], returns [N, E])``.
    """
    nxt, rew, term = (np.asarray(a) for a in (game.next_state, game.reward, game.terminal))
    rv, hv = np.asarray(game.robot_valid), np.asarray(game.human_valid)
    gamma = float(game.discount)
    r_min, r_max = (float(v) for v in game.reward_range)
    lower = min(0.0, r_min) / (1 - gamma)
    n = num_learners
    q_r = np.broadcast_to(np.where(term[:, None], 0.0, lower), rv.shape).astype(np.float32)[None].repeat(n, 0)
    q_h = np.broadcast_to(np.where(term[:, None], 0.0, lower), hv.shape).astype(np.float32)[None].repeat(n, 0)
    w = np.zeros((n, 2))
    idx = np.arange(n)
    returns = np.zeros((n, num_episodes), np.float32)
    lo, hi = r_min / (1 - gamma), r_max / (1 - gamma)
    for e in range(num_episodes):
        burning = e < burn_in
        use_habit = rng.random(n) < eta0
        eta = 1 / (1 + np.exp(w[:, 1] - w[:, 0])) if burn_in > 0 else np.full(n, eta0)
        weight = (use_habit.astype(float) if burning else eta)[:, None]
        x = np.full(n, int(game.start_state))
        done = term[x].copy()
        ret, disc = np.zeros(n), 1.0
        for _ in range(max_steps):
            if done.all():
                break
            u = rng.random((2, n))
            a_r = _draw(_eps_greedy(q_r[idx, x], rv[x], eps_robot), u[0])
            pi_h = weight * habit[x] + (1 - weight) * _eps_greedy(q_h[idx, x], hv[x], eps_human)
            a_h = _draw(pi_h, u[1])
            y, r = nxt[x, a_r, a_h], rew[x, a_r, a_h]
            live = ~done
            cont = np.where(term[y], 0.0, gamma)
            skip = np.where(live, 0.0, -np.inf)
            q_r[idx, x, a_r] = np.maximum(q_r[idx, x, a_r], r + cont * q_r[idx, y].max(axis=1) + skip)
            q_h[idx, x, a_h] = np.maximum(q_h[idx, x, a_h], r + cont * q_h[idx, y].max(axis=1) + skip)
            ret += np.where(live, disc * r, 0.0)
            disc *= gamma
            x = np.where(live, y, x)
            done = done | term[x]
        returns[:, e] = ret
        if burning:
            which = np.where(use_habit, 0, 1)
            w[idx, which] += lr * ((ret - lo) / (hi - lo) - w[idx, which])
    eta = 1 / (1 + np.exp(w[:, 1] - w[:, 0])) if burn_in > 0 else np.full(n, eta0)
    return q_r, q_h, eta, returns


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learners", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=5000)
    parser.add_argument("--max-steps", type=int, default=60)
    args = parser.parse_args(argv)
    n, num_e, num_t = args.learners, args.episodes, args.max_steps
    options = dict(eps_human=0.1, eps_robot=0.1, burn_in=min(500, num_e // 10), eta0=0.5)
    task = get_task("recipe")
    game = q_task(task)
    habit = fig4a_habit(task, np.asarray(game.human_valid))
    print(f"recipe: {task.num_states} states, {len(task.robot_actions)} robot x {len(task.human_actions)} human "
          f"actions; {n} learners x {num_e} episodes (<= {num_t} steps), adaptive person, burn-in {options['burn_in']}")

    def learn(seed):
        keys = jax.random.split(jax.random.PRNGKey(seed), n)
        out = distributed_q_learning(game, keys, habit_probs=habit, human="adaptive", num_episodes=num_e,
                                     max_steps=num_t, score_lr=0.1, **options)
        return jax.block_until_ready(out)

    t0 = time.perf_counter()
    learn(0)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = learn(1)
    second = time.perf_counter() - t0

    t0 = time.perf_counter()
    _, _, eta_np, ret_np = numpy_learn(game, habit, np.random.default_rng(0), n, num_e, num_t, lr=0.1, **options)
    numpy_time = time.perf_counter() - t0

    tail = min(500, num_e)
    print(f"jax   first call (with compilation) {first:7.2f} s   compiled {second:7.2f} s")
    print(f"numpy                                          {numpy_time:7.2f} s   "
          f"ratio numpy / jax compiled {numpy_time / second:6.1f}x")
    print(f"mean return of the last {tail} episodes: jax {float(np.asarray(out.returns)[:, -tail:].mean()):.3f}, "
          f"numpy {float(ret_np[:, -tail:].mean()):.3f}; mean eta: jax {float(np.asarray(out.eta).mean()):.4f}, "
          f"numpy {float(eta_np.mean()):.4f}")


if __name__ == "__main__":
    main()
