"""Model comparison, posterior predictive, and simulation-based calibration."""

import jax
import numpy as np
import pytest

from coadapt.inference import compare_k, fit, posterior_predictive, sbc, uniformity
from coadapt.models import bam
from coadapt.robots import fixed_robot
from coadapt.tasks import simulate, table_carrying

TASK = table_carrying(max_steps=25)


@pytest.fixture(scope="module")
def logs_k3():
    key = jax.random.PRNGKey(11)
    alpha = jax.random.beta(key, 2.0, 2.0, (30,))
    logs, _ = simulate(TASK, fixed_robot(TASK), bam.human_policy(TASK, 3), bam.Params.create(alpha, 0.05), key, 3, 25)
    return logs


def test_compare_k_prefers_the_true_memory_and_beats_the_null(logs_k3):
    table, fits = compare_k(logs_k3, TASK, ks=(1, 3), eps=0.05, alpha_prior="grid", progress=False)
    assert list(table.index)[0] == "k=3" and list(table.index)[-1] == "null"
    assert set(fits) == {"k=1", "k=3", "null"}


def test_null_log_likelihood_is_exact_alpha_zero(logs_k3):
    from coadapt.inference import null_fit

    null = null_fit(logs_k3, TASK, k=3, eps=0.05, draws=10)
    feats = bam.features(logs_k3, TASK, 3)
    steps = bam.log_likelihood_steps(np.zeros(30, np.float32), 0.05, feats)
    per_p = np.asarray(jax.ops.segment_sum(steps.sum(1), feats.participant, num_segments=30))
    np.testing.assert_allclose(null.log_likelihood["human_action"].values[0, 0], per_p, rtol=1e-5)
    inferred = null_fit(logs_k3, TASK, k=3, draws=500)
    assert 0.0 < float(inferred.posterior["eps"].mean()) < 1.0


def test_posterior_predictive_replays_logged_steps(logs_k3):
    post = fit(logs_k3, TASK, alpha_prior="grid", eps=0.05, progress=False)
    pp = posterior_predictive(post, logs_k3, TASK, num_draws=40, seed=1)
    acts = pp.posterior_predictive["human_action"]
    assert acts.dims == ("chain", "draw", "step") and acts.shape[-1] == int(logs_k3.mask.sum())
    # the replicated share of robot-mode actions tracks each participant's posterior alpha
    share = pp.posterior_predictive["agree_robot_share"].mean(("chain", "draw")).values
    alpha = post.posterior["alpha"].mean(("chain", "draw")).values
    ok = np.isfinite(share)
    assert np.corrcoef(share[ok], alpha[ok])[0, 1] > 0.8


def test_simulated_predictive_goal_share_tracks_alpha(logs_k3):
    from coadapt.inference import simulate_predictive

    post = fit(logs_k3, TASK, alpha_prior="grid", eps=0.05, progress=False)
    sim = simulate_predictive(post, TASK, fixed_robot(TASK), num_draws=10, seed=2)
    assert sim["final_state"].dims == ("draw", "participant", "session")
    goal1 = (sim["final_state"] == TASK.num_states - 1).mean(("draw", "session")).values
    alpha = post.posterior["alpha"].mean(("chain", "draw")).values
    assert np.corrcoef(goal1, alpha)[0, 1] > 0.5


def test_uniformity_test_detects_skew():
    rng = np.random.default_rng(0)
    assert min(uniformity(rng.integers(0, 101, 500), 100)) > 0.01
    assert max(uniformity(rng.integers(0, 30, 500), 100)) < 1e-6


@pytest.mark.slow
def test_sbc_runs_vmapped():
    r = sbc(num_replications=4, num_participants=4, warmup=50, draws=20, thin=1)
    assert set(r.ranks) == {"alpha_mean", "alpha_concentration", "eps", "alpha[0]"}
    assert all(0 <= v.min() and v.max() <= 20 for v in r.ranks.values())


@pytest.mark.slow
def test_sbc_uniform_ranks_and_the_wrong_model_fails():
    """100 replications of 20 participants x 3 sessions; fitting k = 1 to k = 3 data must fail."""
    good = sbc(num_replications=100, num_participants=20, k=3, seed=0)
    assert good.min_p() > 0.01, (good.chi2_p, good.ks_p)
    for name in ("alpha_mean", "alpha[0]"):
        assert good.chi2_p[name] > 0.01 and good.ks_p[name] > 0.01
    wrong = sbc(num_replications=100, num_participants=20, k=3, fit_k=1, seed=0)
    assert wrong.min_p() < 1e-3, (wrong.chi2_p, wrong.ks_p)
    assert min(wrong.chi2_p["alpha[0]"], wrong.ks_p["alpha[0]"], wrong.chi2_p["alpha_mean"], wrong.ks_p["alpha_mean"]) < 0.01
