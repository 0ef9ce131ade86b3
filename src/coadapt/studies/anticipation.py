"""Table 1 of the anticipatory-planning paper in simulation (``coadapt study anticipation``, SPEC 9).

**People.** Simulated people with known ``eta ~ Uniform(0, 1)`` and eps 0.1
(`coadapt.models.habit.simulate_study`): each works alone first (5 ``solo`` sessions, their
own latent style), which gives their habit ``pi_d`` (SPEC 8); with a robot they act by Eq. 3.

**Leave one environment out.** For each activity (``recipe``, ``table-setting``) a few
environments are drawn (`coadapt.tasks.environments`). For each test environment the
population's ``eta`` is fitted (``fit habit``, eta_i with a uniform prior and eps 0.1, exact)
on the joint sessions (random robot) of other people in the *other* environments; the test
people's habits come from their own solo sessions in the test environment, which is what a
robot watching them first would have. Every robot then works one session with each test
person.

**Robots** (the paper's rows, then coadapt's planners):

* ``chance``: uniform over its valid actions (`coadapt.tasks.robots.random_robot`);
* ``mental-model-mdp``: the cross-training mental model (`coadapt.models.mental_model`) from the
  person's solo sessions, transitions by counts with a pre-observation count of 1, the task's
  team reward, solved by value iteration: the human is part of the dynamics, not an agent;
* ``eps-optimal``, ``habit``, ``adaptive``: distributed Q-learning (`coadapt.robots.q_learning`,
  Alg. 1-2) trained against that model of the person (with the person's habit);
* ``best-response``: the exact best response to the blend at the fitted population's mean eta
  (`coadapt.planning.habit.best_response`);
* ``eta-momdp``: ``eta`` hidden on {0, 0.5, 1} with the fitted population as prior
  (`coadapt.planning.habit.blend_momdp`, solved by `coadapt.planning.solve`), the robot's
  belief updated from the person's actions (`coadapt.robots.belief_robot`).

**Metrics** (paper Sec. 5.1): % time saving ``(n_h - n_c) / n_h`` with ``n_h`` the
environment's shortest solo path (`ObjectTables.solo_steps`) and ``n_c`` the steps the team
took (the session's cap when unfinished); % conflicts: steps where both acted on the same
object (the robot's action overridden) over all steps. Means over test people (each person's
mean over their sessions), with 95% bootstrap intervals (``ci95``) of time saving; and the
eta-MOMDP's discounted return minus the mean-eta best response's, paired by person.

Letters: X states, R robot actions, H human actions, P people, E environments.
"""

from __future__ import annotations

import numpy as np

PAPER = {
    "recipe": {"chance": {"time_saving": 3.3}, "mental-model-mdp": {"time_saving": -2.6},
               "eps-optimal": {"time_saving": 27.5}, "habit": {"time_saving": 28.4}, "adaptive": {"time_saving": 32.8}},
    "table-setting": {"chance": {"time_saving": 10.5}, "mental-model-mdp": {"time_saving": 30.4},
                      "eps-optimal": {"time_saving": 45.6}, "habit": {"time_saving": 48.1},
                      "adaptive": {"time_saving": 48.5}},
    "overall_conflicts": {"chance": 3.7, "mental-model-mdp": 6.4, "eps-optimal": 13.5, "habit": 11.9, "adaptive": 13.7},
}
"""Koppula et al., Table 1 (% time saving per activity; % conflicts overall)."""

MODELS = ("chance", "mental-model-mdp", "eps-optimal", "habit", "adaptive", "best-response", "eta-momdp")
ETA_GRID = (0.0, 0.5, 1.0)
GRID_RESOLUTION = 6
EPS = 0.1


def anticipation_study(participants: int = 8, seed: int = 0, *, activities=("recipe", "table-setting"),
                       environments_per_activity: int = 3, training_people: int = 12, episodes: int = 3000,
                       sessions: int = 10, progress: bool = True) -> dict:
    """Run the study (module docstring); returns SPEC 9's JSON object.

    Args:
      participants: test people per environment.
      seed: every random draw follows from it.
      activities: the activities (`coadapt.tasks.environments`).
      environments_per_activity: environments drawn per activity (each is left out once).
      training_people: people per environment whose joint sessions fit the population's eta.
      episodes: Q-learning episodes per learner.
      sessions: sessions each robot works with each test person (each from the start, the
        eta-MOMDP's belief reset; the person's figures are their means).
      progress: a line per environment on stderr.

    Returns:
      ``{"tasks": {activity: {model: {"time_saving": %, "ci95": [lo, hi], "conflicts": %, "return": mean
      discounted return, "n": N}}}, "momdp_minus_best_response": {activity: {"mean", "ci95", "n"}} (the
      eta-MOMDP's discounted return minus the mean-eta best response's, paired by person),
      "eta_fitted": {...}, "paper": PAPER}``.
    """
    import sys

    import jax

    from coadapt.tasks import environments

    key = jax.random.PRNGKey(int(seed))
    tasks_out, fitted, momdp_gain = {}, {}, {}
    for a_i, activity in enumerate(activities):
        envs = environments(activity, int(environments_per_activity), seed=int(seed) + a_i)
        key, key_train = jax.random.split(key)
        train = [_training_people(task, k, int(training_people)) for task, k in
                 zip(envs, jax.random.split(key_train, len(envs)))]
        rows = {m: {"saving": [], "return": [], "conflicts": [], "steps": 0} for m in MODELS}
        for e, task in enumerate(envs):
            key, key_env = jax.random.split(key)
            eta_draws = np.concatenate([train[j] for j in range(len(envs)) if j != e])
            fitted[task.name] = {"eta_mean": float(eta_draws.mean())}
            for model, (saving, returns, conflicts, steps) in _environment(task, key_env, int(participants), eta_draws,
                                                                           int(episodes), int(sessions)).items():
                rows[model]["saving"].extend(saving)
                rows[model]["return"].extend(returns)
                rows[model]["conflicts"].append(conflicts)
                rows[model]["steps"] += steps
            if progress:
                print(f"anticipation: {activity} environment {e + 1}/{len(envs)} ({task.name}) done", file=sys.stderr)
        tasks_out[activity] = {m: _cell(v, int(seed)) for m, v in rows.items()}
        gain = np.asarray(rows["eta-momdp"]["return"]) - np.asarray(rows["best-response"]["return"])
        momdp_gain[activity] = {"mean": float(gain.mean()), "ci95": _bootstrap(gain, int(seed)), "n": int(gain.size)}
    return {"tasks": tasks_out, "momdp_minus_best_response": momdp_gain, "eta_fitted": fitted, "paper": PAPER}


def _bootstrap(values, seed):
    from coadapt.studies._stats import bootstrap_mean

    return bootstrap_mean(np.asarray(values, np.float64), seed)


def _cell(values, seed):
    saving = np.asarray(values["saving"], np.float64)
    conflicts = 100.0 * float(np.sum(values["conflicts"])) / max(1, values["steps"])
    return {"time_saving": float(saving.mean()), "ci95": _bootstrap(saving, seed), "conflicts": conflicts,
            "return": float(np.mean(values["return"])), "n": int(saving.size)}


def _training_people(task, key, num):
    """Posterior draws of the population's eta from people's joint sessions in ``task`` (random robot)."""
    import warnings

    import jax

    from coadapt.inference import fit
    from coadapt.models import habit as hb

    key_eta, key_sim = jax.random.split(key)
    eta = np.asarray(jax.random.uniform(key_eta, (num,)))
    study = hb.simulate_study(task, key_sim, eta, eps=EPS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an exact fit: no sampler diagnostics to heed
        post = fit(study.sessions, task, model="habit", eta_prior="uniform", eps=EPS, chains=1, draws=200, progress=False,
                   prior_draws=0, step_log_likelihood=False)
    return post.posterior["eta"].values.reshape(-1)


def _environment(task, key, num, eta_draws, episodes, sessions):
    """Every robot's sessions with ``num`` new people in one environment: ``{model: (savings, returns, conflicts, steps)}``.

    Each robot meets the same people with the same random stream (``fold_in(key_play, i)``), so
    the robots' results are paired by person."""
    import jax
    import jax.numpy as jnp

    from coadapt.logs import take_participants
    from coadapt.models import habit as hb
    from coadapt.models.mental_model import initial_model, forward_update, solve as solve_mental
    from coadapt.planning import solve
    from coadapt.planning.habit import best_response, blend_momdp
    from coadapt.robots import belief_robot, distributed_q_learning, greedy_robot_actions, q_task
    from coadapt.tasks import decisions, random_robot, rollout, state_table_robot, task_arrays
    from coadapt.tasks.objects import object_tables

    tables = object_tables(task)
    key_people, key_q, key_play = jax.random.split(key, 3)
    eta_true = jax.random.uniform(jax.random.fold_in(key_people, 1), (num,))
    people = hb.simulate_study(task, key_people, eta_true, eps=EPS, joint_sessions=0)
    habits = np.asarray(people.params.habit)  # [P, X, H]
    opt = np.asarray(people.params.optimal[0])
    person = hb.human_policy(task)
    mean_eta = float(np.mean(eta_draws))
    hist = np.histogram(np.clip(eta_draws, 0, 1), bins=[-0.01, 0.25, 0.75, 1.01])[0].astype(np.float64) + 1.0
    prior = hist / hist.sum()

    game = q_task(task)
    humans = ["eps-optimal", "habit", "adaptive"]
    q_keys = jax.random.split(key_q, 3 * num)
    stacked = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (3 * num,) + jnp.shape(v)), game)
    learned = distributed_q_learning(stacked, q_keys, habit_probs=jnp.asarray(np.tile(habits, (3, 1, 1))),
                                     human=[h for h in humans for _ in range(num)], num_episodes=episodes,
                                     max_steps=task.max_steps, eps_human=EPS)
    q_tables = np.asarray(greedy_robot_actions(learned.q_robot, jnp.asarray(tables.robot_valid)))  # [3P, X]

    d = decisions(task)
    solo = people.sessions
    out = {}
    for model in MODELS:
        savings, returns, conflicts, steps = [], [], 0, 0
        for i in range(num):
            params = hb.Params(eta_true[i:i + 1], jnp.asarray(habits[i:i + 1]), jnp.asarray(opt[None]))
            if model == "chance":
                robot = random_robot(task)
            elif model == "mental-model-mdp":
                mm = forward_update(initial_model(d, pre_observation_count=1.0, initial_reward="task"), d,
                                    take_participants(solo, [i]))
                robot = state_table_robot(np.asarray(solve_mental(mm, d)[1]))
            elif model in humans:
                robot = state_table_robot(q_tables[humans.index(model) * num + i])
            elif model == "best-response":
                robot = state_table_robot(best_response(task, hb.action_probs(mean_eta, habits[i], opt)).actions)
            else:
                m = blend_momdp(task, habits[i], opt, eta_grid=ETA_GRID, prior=prior)
                # the robot acts on its exact belief by lookahead on the grid's upper values: no
                # certified lower bound is needed, and a coarse grid over 3 values suffices
                robot = belief_robot(m, solve(m, resolution=GRID_RESOLUTION, lower_bound=False, progress=False),
                                     carry_belief=False)
            run = rollout(task_arrays(task), robot, person, params, jax.random.fold_in(key_play, i), sessions,
                          task.max_steps)
            mask = np.asarray(run.mask[0])  # [S, T]
            done = np.asarray(task.terminal)[np.asarray(run.final_state[0])]
            n_c = np.where(done, mask.sum(1), task.max_steps)
            savings.append(float(np.mean(100.0 * (tables.solo_steps - n_c) / tables.solo_steps)))
            returns.append(float(np.mean(np.asarray(run.discounted_return[0]))))
            x, a_r, a_h = (np.asarray(v[0])[mask] for v in (run.state, run.robot_action, run.human_action))
            conflicts += int(np.asarray(tables.conflict)[x, a_r, a_h].sum())
            steps += int(mask.sum())
        out[model] = (savings, returns, conflicts, steps)
    return out


def table(result: dict) -> str:
    """The study's % time saving (with intervals) and % conflicts beside Table 1's."""
    lines = []
    for activity, cells in result["tasks"].items():
        paper = result["paper"].get(activity, {})
        lines.append(f"{activity}: % time saving (95% interval), % conflicts; paper's time saving")
        for model, c in cells.items():
            ref = paper.get(model, {}).get("time_saving")
            lines.append(f"  {model:<18} {c['time_saving']:6.1f} [{c['ci95'][0]:6.1f}, {c['ci95'][1]:6.1f}]  "
                         f"{c['conflicts']:5.1f}   {'-' if ref is None else f'{ref:.1f}'}")
    for activity, g in result.get("momdp_minus_best_response", {}).items():
        lines.append(f"{activity}: eta-MOMDP minus best response to the mean eta (discounted return, paired): "
                     f"{g['mean']:+.3f} [{g['ci95'][0]:+.3f}, {g['ci95'][1]:+.3f}], n = {g['n']}")
    return "\n".join(lines)
