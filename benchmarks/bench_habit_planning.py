"""The planned best response against the Q-learning robot, per environment, with wall times.

For each recipe and table-setting environment, one simulated person (their habit from 5 solo
sessions, eta = 0.5, eps 0.1): the exact best response to their blend (value iteration on the
MDP with the person folded in, `coadapt.planning.habit.best_response`) and the greedy robot of
distributed Q-learning trained against the same adaptive person (`coadapt.robots.q_learning`,
known eta: no burn-in), both evaluated exactly against that person (`policy_value`). The best
response is optimal, so its value is an upper bound on every robot's; the ratio of wall times
is planner against learner in the same process.

    python benchmarks/bench_habit_planning.py [--environments 4] [--episodes 5000]
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.models import habit as hb
from coadapt.planning.habit import best_response, policy_value
from coadapt.robots import distributed_q_learning, greedy_robot_actions, q_task
from coadapt.tasks import environments
from coadapt.tasks.objects import object_tables


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--environments", type=int, default=4)
    p.add_argument("--episodes", type=int, default=5000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    print(f"{'environment':<42} {'X':>4} {'best resp.':>10} {'Q-learning':>10} {'plan s':>7} {'learn s':>8}")
    worst = np.inf
    for activity in ("recipe", "table-setting"):
        for task in environments(activity, args.environments, seed=args.seed):
            key = jax.random.PRNGKey(args.seed)
            people = hb.simulate_study(task, key, [0.5], joint_sessions=0)
            habit, opt = np.asarray(people.params.habit[0]), np.asarray(people.params.optimal[0])
            probs = np.asarray(hb.action_probs(0.5, habit, opt))
            t0 = time.perf_counter()
            br = best_response(task, probs)
            t_plan = time.perf_counter() - t0
            t0 = time.perf_counter()
            out = distributed_q_learning(q_task(task), jax.random.split(key, 1), habit_probs=jnp.asarray(habit[None]),
                                         human="adaptive", num_episodes=args.episodes, max_steps=task.max_steps,
                                         eps_human=0.1, burn_in=0, eta0=0.5)
            actions = np.asarray(greedy_robot_actions(out.q_robot, jnp.asarray(object_tables(task).robot_valid)))[0]
            t_learn = time.perf_counter() - t0
            v_br = br.values[task.start_state]
            v_q = policy_value(task, probs, actions)[task.start_state]
            worst = min(worst, v_br - v_q)
            print(f"{task.name:<42} {task.num_states:>4} {v_br:>10.3f} {v_q:>10.3f} {t_plan:>7.3f} {t_learn:>8.2f}")
    print(f"smallest margin best response - Q-learning: {worst:.4f} (>= 0: the planner is at least as good everywhere)")


if __name__ == "__main__":
    main()
