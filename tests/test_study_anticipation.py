"""`coadapt study anticipation`: the JSON of SPEC 9, every robot's cell, and the planner's bound."""

import jax
import numpy as np
import pytest

from coadapt.models import habit as hb
from coadapt.planning.habit import best_response, policy_value
from coadapt.robots import distributed_q_learning, greedy_robot_actions, q_task
from coadapt.studies.anticipation import MODELS, anticipation_study, table
from coadapt.tasks import environments, get_task


@pytest.mark.slow
def test_small_study_has_every_model_and_the_papers_figures():
    r = anticipation_study(participants=2, environments_per_activity=2, training_people=4, episodes=200,
                           activities=("recipe",))
    cells = r["tasks"]["recipe"]
    assert set(cells) == set(MODELS)
    for c in cells.values():
        assert c["n"] == 4 and c["ci95"][0] <= c["time_saving"] <= c["ci95"][1]
        assert -400 <= c["time_saving"] < 100 and 0 <= c["conflicts"] <= 100
    assert r["paper"]["recipe"]["adaptive"]["time_saving"] == 32.8
    assert "eta-momdp" in table(r)
    gain = r["momdp_minus_best_response"]["recipe"]
    assert gain["n"] == 4 and gain["ci95"][0] <= gain["mean"] <= gain["ci95"][1]


@pytest.mark.parametrize("name", ["recipe", "table-setting"])
def test_the_best_response_is_at_least_the_q_learning_robot(name):
    task = get_task(name)
    study = hb.simulate_study(task, jax.random.PRNGKey(2), [0.5], joint_sessions=0)
    habit, opt = np.asarray(study.params.habit[0]), np.asarray(study.params.optimal[0])
    probs = np.asarray(hb.action_probs(0.5, habit, opt))
    br = best_response(task, probs)
    out = distributed_q_learning(q_task(task), jax.random.split(jax.random.PRNGKey(0), 1), habit_probs=habit[None],
                                 human="adaptive", num_episodes=500, max_steps=task.max_steps, burn_in=0, eta0=0.5)
    actions = np.asarray(greedy_robot_actions(out.q_robot, task.objects.robot_valid))[0]
    v_q = policy_value(task, probs, actions)
    live = ~np.asarray(task.terminal)
    assert (br.values[live] >= v_q[live] - 1e-3).all()
    np.testing.assert_allclose(policy_value(task, probs, br.actions), br.values, atol=1e-3)


def test_environments_differ_and_the_study_names_them():
    names = [t.name for t in environments("recipe", 3, seed=0)]
    assert len(set(names)) == 3
