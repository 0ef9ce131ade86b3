"""Simulation-based calibration of the habit/optimal blend (`coadapt.inference.sbc_habit`).

Fast: per-person eps in `habit.simulate_study`, the prior draws, the replications' rows
against the fit pipeline's own, the refused inputs, and a smoke run of `habit_sbc`. Slow:
the calibration itself (uniform ranks for the right model) and a negative control (the
habits replaced by uniform ones) that must fail.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer.util import log_density

from coadapt.errors import InputError
from coadapt.inference import habit_sbc
from coadapt.inference.sbc_habit import pad_rows, prior_draws, replication_rows
from coadapt.logs import take_participants
from coadapt.models import habit, habit_hooks, habit_model as hm
from coadapt.tasks import get_task

R, P = 4, 3  # the smoke run's sizes: its simulation compiles once for this module


@pytest.fixture(scope="module")
def task():
    return get_task("recipe")


@pytest.fixture(scope="module")
def study(task):
    eps = np.array([0.0, 1.0, 0.2] * R, np.float32)
    eta = np.tile([0.0, 0.0, 0.6], R)
    return habit.simulate_study(task, jax.random.PRNGKey(7), eta, eps=eps, solo_sessions=2, joint_sessions=2)


def test_simulate_study_takes_one_eps_per_person(task, study):
    tables = habit.optimal(task)
    for i, e in enumerate([0.0, 1.0, 0.2]):
        np.testing.assert_allclose(study.params.optimal[i], habit.optimal_probs(tables, eps=e), atol=1e-6)
    # eta = 0 and eps = 0: only optimal actions in the joint sessions; eps = 1: uniform over the valid ones
    s = study.sessions
    joint = (np.asarray(s.condition) == habit.JOINT)[:, None] & s.mask
    best = np.asarray(tables.best)[s.state, s.human_action] > 0
    assert best[joint & (s.participant[:, None] % P == 0)].all()
    assert not best[joint & (s.participant[:, None] % P == 1)].all()
    # a scalar is the same as that value for everyone; a wrong shape is refused
    key = jax.random.PRNGKey(1)
    one = habit.simulate_study(task, key, [0.3, 0.7], eps=0.2, solo_sessions=1, joint_sessions=1)
    each = habit.simulate_study(task, key, [0.3, 0.7], eps=np.full(2, 0.2), solo_sessions=1, joint_sessions=1)
    np.testing.assert_array_equal(one.sessions.human_action, each.sessions.human_action)
    with pytest.raises(InputError, match="one per person"):
        habit.simulate_study(task, key, [0.3, 0.7], eps=[0.1, 0.2, 0.3], solo_sessions=1, joint_sessions=1)


def test_prior_draws_have_the_models_prior():
    d = prior_draws(jax.random.PRNGKey(0), 5000, 2)  # tolerances: about 4 standard errors
    assert abs(float(d["eta_mean"].mean()) - 0.5) < 0.016
    log_conc = np.log(np.asarray(d["eta_concentration"]))
    assert abs(log_conc.mean() - hm.CONCENTRATION_LOC) < 0.07 and abs(log_conc.std() - hm.CONCENTRATION_SCALE) < 0.05
    a, b = hm.EPS_PRIOR
    assert abs(float(d["eps"].mean()) - a / (a + b)) < 0.003
    # eta_i | (mean, concentration) ~ Beta: marginally its mean is E[mean] = 1/2
    assert abs(float(d["eta"].mean()) - 0.5) < 0.016 and float(d["eta"].min()) >= 0 and float(d["eta"].max()) <= 1
    assert (prior_draws(jax.random.PRNGKey(0), 3, 2, eps=0.05)["eps"] == np.float32(0.05)).all()


def test_replication_rows_are_the_pipelines_rows_padded(task, study):
    rows = replication_rows(study.sessions, task, R, P)
    assert rows.count.shape[0] == R and rows.count.shape[1] & (rows.count.shape[1] - 1) == 0
    nodes = habit_hooks.features(study.sessions, task).nodes
    point = {"eta_mean": jnp.float32(0.4), "eta_concentration": jnp.float32(3.0), "eps": jnp.float32(0.15)}
    for r in range(R):
        own = take_participants(study.sessions, np.arange(r * P, (r + 1) * P))
        data = habit_hooks.features(own, task)  # what fit(own, task, model="habit") scores
        mine = jax.tree_util.tree_map(lambda v: v[r], rows)
        real = np.asarray(mine.count) > 0
        n = int(real.sum())
        assert real[:n].all() and n == int((np.asarray(data.rows.count) > 0).sum())
        for name in ("participant", "count", "habit", "action"):
            np.testing.assert_array_equal(np.asarray(getattr(mine, name))[:n], np.asarray(getattr(data.rows, name))[:n])
        kw = dict(num_participants=P, nodes=nodes)
        ours = log_density(hm.habit_rows, (mine,), kw, point)[0]
        theirs = log_density(hm.habit_rows, (data.rows,), kw, point)[0]
        assert float(ours) == pytest.approx(float(theirs), abs=1e-3)
    uniform = replication_rows(study.sessions, task, R, P, fit_habits="uniform")
    valid = np.asarray(uniform.optimal.valid)
    on = np.asarray(uniform.count) > 0
    np.testing.assert_allclose(np.asarray(uniform.habit)[on], (1.0 / valid.sum(-1))[on], rtol=1e-6)
    with pytest.raises(InputError, match="do not fit"):
        pad_rows(mine, 1)
    with pytest.raises(InputError, match="not 3 replications x 3"):
        replication_rows(study.sessions, task, 3, P)


@pytest.mark.parametrize("kw, match", [
    (dict(participant=3, num_participants=3), "participant=3"),
    (dict(fit_habits="habitual"), "fit_habits"),
    (dict(eps=1.5), "eps=1.5"),
    (dict(fit_eps=-0.1), "fit_eps"),
    (dict(draws=3, thin=4), "draws // thin"),
    (dict(num_replications=1), "num_replications"),
    (dict(num_nodes=4), "num_nodes"),
])
def test_habit_sbc_refuses_bad_input(kw, match):
    with pytest.raises(InputError, match=match):
        habit_sbc(**kw)


def test_habit_sbc_runs_vmapped_with_ranks_in_range():
    r = habit_sbc(num_replications=R, num_participants=P, solo_sessions=2, joint_sessions=2, warmup=20, draws=10, thin=1)
    assert set(r.ranks) == {"eta_mean", "eta_concentration", "eps", "eta[0]"} and r.num_draws == 10
    for name, ranks in r.ranks.items():
        assert ranks.shape == (R,) and 0 <= ranks.min() and ranks.max() <= 10
        assert r.truth[name].shape == (R,)
    assert np.all((r.truth["eps"] > 0) & (r.truth["eps"] < 1))
    assert 0.0 <= r.min_p() <= 1.0


@pytest.mark.slow
def test_habit_sbc_is_calibrated_and_uniform_habits_fail():
    """100 replications of 6 people x (5 solo + 5 joint sessions); fitting uniform habits must fail.

    Measured (jax 0.10.2, numpyro 0.22, CPU): the right model's smallest p-value 0.115
    (chi-square of eta_concentration), 143 s on two loaded cores; the control 1e-33 (eta_mean), 77 s.
    """
    good = habit_sbc(seed=0)
    assert set(good.ranks) == {"eta_mean", "eta_concentration", "eps", "eta[0]"}
    assert good.min_p() > 0.01, (good.chi2_p, good.ks_p)
    wrong = habit_sbc(num_replications=30, warmup=100, draws=100, fit_habits="uniform", seed=0)
    assert wrong.min_p() < 1e-3, (wrong.chi2_p, wrong.ks_p)
    assert min(wrong.chi2_p["eta_mean"], wrong.ks_p["eta_mean"], wrong.chi2_p["eta[0]"], wrong.ks_p["eta[0]"]) < 1e-3
