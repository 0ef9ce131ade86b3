"""Parameter recovery of the habit/optimal blend: 40 simulated people on `recipe`, each with
5 solo and 10 joint sessions (a random robot, eps 0.1), fitted by `fit(..., model="habit")`
with its defaults (hierarchical Beta population, eps inferred), by NUTS and by SVI."""

import jax
import numpy as np
import pytest

from coadapt.inference import fit
from coadapt.models import habit
from coadapt.tasks import get_task

NUM_PEOPLE = 40


@pytest.fixture(scope="module")
def study():
    task = get_task("recipe")
    # eta ~ Uniform(0, 1): a wide population, habit followers and optimisers alike, so the
    # correlation is not carried by a narrow spread of the truths
    eta = jax.random.uniform(jax.random.PRNGKey(1), (NUM_PEOPLE,))
    st = habit.simulate_study(task, jax.random.PRNGKey(2), eta, eps=0.1, solo_sessions=5, joint_sessions=10)
    return task, st


def _recovery(post, truth, level=0.9):
    eta = post.posterior["eta"].values.reshape(-1, NUM_PEOPLE)
    lo, hi = np.quantile(eta, [(1 - level) / 2, (1 + level) / 2], axis=0)
    coverage = float(((lo <= truth) & (truth <= hi)).mean())
    corr = float(np.corrcoef(eta.mean(0), truth)[0, 1])
    return coverage, corr


@pytest.mark.slow
def test_nuts_recovers_each_persons_eta(study):
    task, st = study
    truth = np.asarray(st.params.eta)
    post = fit(st.sessions, task, model="habit", chains=2, warmup=500, draws=500, seed=1, progress=False,
               prior_draws=0)
    coverage, corr = _recovery(post, truth)
    # measured: coverage 0.975, correlation 0.945 (three other simulated studies: 0.85-0.875, 0.815-0.875)
    assert 0.8 <= coverage <= 1.0, coverage
    assert corr >= 0.8, corr
    eps = post.posterior["eps"].values.ravel()
    assert np.quantile(eps, 0.01) < 0.1 < np.quantile(eps, 0.99)


@pytest.mark.slow
def test_svi_recovers_each_persons_eta(study):
    task, st = study
    truth = np.asarray(st.params.eta)
    post = fit(st.sessions, task, model="habit", method="svi", svi_steps=3000, draws=1000, seed=1, progress=False,
               prior_draws=0)
    coverage, corr = _recovery(post, truth)
    # the guide covers only (eta_mean, eta_concentration, eps); every eta_i is then drawn from
    # its exact conditional, so the per-person posteriors are close to NUTS's (here 0.95 and
    # 0.944; over three other simulated studies coverage 0.85 and correlation 0.815-0.875, as NUTS)
    assert 0.8 <= coverage <= 1.0, coverage
    assert corr >= 0.8, corr
