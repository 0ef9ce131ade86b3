"""BAM fitted to logs: quadrature, collapsed sampling, NUTS/SVI agreement, coverage, layout."""

import warnings

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.errors import ImpossibleObservation
from scipy.special import betaln

from coadapt.inference import diagnostics, ess_bulk, fit, rhat, summary
from coadapt.models import bam_conditional as conditional
from coadapt.logs import sessions_from_arrays
from coadapt.models import bam, bam_model as bm
from coadapt.robots import fixed_robot
from coadapt.tasks import simulate, table_carrying

TASK = table_carrying(max_steps=25)
LAYOUT = bm.class_layout(2)


def study(key, alpha, eps=0.05, k=3, sessions=3):
    params = bam.Params.create(alpha=jnp.asarray(alpha), eps=eps, preferred_mode=TASK.preferred_mode)
    logs, _ = simulate(TASK, fixed_robot(TASK), bam.human_policy(TASK, k), params, key, sessions, 25)
    return logs


def brute_posterior_mean(feats, eps, grid_size=20001):
    """Posterior mean of each participant's alpha under a uniform prior, from the BAM
    equation applied step by step in numpy (no class counts, no quadrature nodes)."""
    alpha = (np.arange(grid_size) + 0.5) / grid_size
    mh, mr, ah = (np.asarray(v) for v in (feats.human_mode_action, feats.robot_mode_action, feats.human_action))
    mask, part = np.asarray(feats.mask), np.asarray(feats.participant)
    loglik = np.zeros((feats.num_participants, grid_size))
    for s, t in zip(*np.nonzero(mask)):
        p = (1 - eps) * (alpha * (ah[s, t] == mr[s, t]) + (1 - alpha) * (ah[s, t] == mh[s, t])) + eps / 2
        loglik[part[s]] += np.log(p)
    w = np.exp(loglik - loglik.max(1, keepdims=True))
    return (w * alpha).sum(1) / w.sum(1)


# --- quadrature and sufficient statistics -------------------------------------------------


def test_quadrature_matches_beta_binomial_when_eps_is_zero():
    """eps = 0 is conjugate: the marginal of (own, robot) counts is a Beta-binomial."""
    nodes = bm.quadrature_nodes()
    for a, b, own, rob in [(0.5, 0.5, 17, 3), (2.0, 5.0, 30, 0), (0.05, 0.2, 0, 30), (1.0, 1.0, 65, 10), (0.3, 0.3, 74, 1), (20.0, 20.0, 30, 30)]:
        rows = jnp.array([[own, rob]], jnp.float32)
        got = float(bm.collapsed_row_log_lik(a / (a + b), a + b, 0.0, rows, LAYOUT, nodes)[0])
        exact = betaln(a + rob, b + own) - betaln(a, b)
        assert abs(got - exact) < 2e-5, (a, b, own, rob, got, exact)


def test_beta_weights_integrate_to_one_with_singular_endpoints():
    nodes = bm.quadrature_nodes()
    for a, b in [(0.01, 0.01), (0.002, 3.0), (5.0, 0.05), (1.0, 1.0), (50.0, 50.0)]:
        assert abs(float(jnp.exp(bm.beta_log_weights(nodes, a, b)).sum()) - 1) < 1e-4


def test_merged_counts_reproduce_the_step_likelihood(key):
    logs = study(key, jax.random.uniform(key, (9,)))
    feats = bam.features(logs, TASK, 3)
    counts = bam.class_counts(feats)
    data = bm.count_data(counts, LAYOUT)
    alpha, eps = jnp.linspace(0.05, 0.95, 9), 0.1
    by_steps = jax.ops.segment_sum(bam.log_likelihood_steps(alpha, eps, feats).sum(1), feats.participant, num_segments=9)
    rows = data.rows[data.row_of_participant]
    dep = (rows * bm.dep_log_probs(alpha[:, None], eps, LAYOUT)[:, 0]).sum(1)
    indep = bm.fixed_log_lik(eps, data._replace(fixed_counts=bm.merge_counts(counts, LAYOUT)[1]), LAYOUT)
    np.testing.assert_allclose(dep + indep, by_steps, rtol=1e-5)
    assert float(data.multiplicity.sum()) == 9


def test_collapsed_marginal_matches_brute_force_integral():
    rows = jnp.array([[12.0, 5.0], [0.0, 0.0], [40.0, 1.0]])
    a, b, eps = 1.3, 2.2, 0.07
    got = np.asarray(bm.collapsed_row_log_lik(a / (a + b), a + b, eps, rows, LAYOUT, bm.quadrature_nodes()))
    x = (np.arange(200000) + 0.5) / 200000
    prior = np.exp((a - 1) * np.log(x) + (b - 1) * np.log1p(-x) - betaln(a, b))
    p_own, p_rob = (1 - eps) * (1 - x) + eps / 2, (1 - eps) * x + eps / 2
    for r, (own, rob) in enumerate(np.asarray(rows)):
        exact = np.log(np.mean(prior * p_own**own * p_rob**rob))
        assert abs(got[r] - exact) < 1e-4


def test_conditional_draws_match_the_exact_posterior(key):
    """eps = 0: alpha | (own, rob) ~ Beta(a + rob, b + own)."""
    rows = jnp.array([[8.0, 2.0], [0.0, 0.0], [1.0, 30.0]])
    n = 20000
    a, b = 0.7, 1.9
    draws = conditional.beta_conditional_draws(key, jnp.full(n, a / (a + b)), jnp.full(n, a + b), jnp.zeros(n), rows,
                                               jnp.array([0, 1, 2, 0]), LAYOUT, bm.quadrature_nodes())
    draws = np.asarray(draws)
    for p, (own, rob) in enumerate([(8, 2), (0, 0), (1, 30), (8, 2)]):
        pa, pb = a + rob, b + own
        mean, var = pa / (pa + pb), pa * pb / ((pa + pb) ** 2 * (pa + pb + 1))
        assert abs(draws[:, p].mean() - mean) < 4 * np.sqrt(var / n) + 1e-3
        assert abs(draws[:, p].var() - var) < 0.05 * var + 1e-4
    assert np.corrcoef(draws[:, 0], draws[:, 3])[0, 1] < 0.05  # same row, independent draws


def test_conditional_draws_are_finite_for_extreme_rows(key):
    rows = jnp.array([[0.0, 0.0], [300.0, 0.0], [0.0, 300.0], [1.0, 64.0], [25.0, 8.0]])
    n = 50000
    draws = conditional.beta_conditional_draws(key, jnp.full(n, 0.3), jnp.full(n, 1.5), jnp.full(n, 0.05), rows,
                                               jnp.repeat(jnp.arange(5), 40), LAYOUT, bm.quadrature_nodes())
    draws = np.asarray(draws)
    assert np.isfinite(draws).all() and draws.min() >= 0.0 and draws.max() <= 1.0


def test_impossible_action_with_eps_zero_names_session_and_step():
    # robot cw, human history ccw; taking an action neither mode gives is impossible only with H > 2,
    # so make one: with eps = 0 and the grid {0}, following the robot is impossible
    logs = sessions_from_arrays([[4, 4, 4]], [[0, 0, 0]], [[1, 1, 0]], [[True] * 3], [0], TASK)
    feats = bam.features(logs, TASK, 3)
    with pytest.raises(ImpossibleObservation, match=r"p0000-s01 step 2"):
        bm.check_possible(feats, 0.0, logs.session_ids, alpha_values=(0.0,))


# --- the online belief update is the grid posterior ----------------------------------------


def test_belief_update_equals_grid_posterior_after_every_step(key):
    logs = study(key, jnp.array([0.1, 0.6, 0.95]), eps=0.1)
    feats = bam.features(logs, TASK, 3)
    grid = jnp.asarray(bam.DEFAULT_ALPHA_GRID)
    log_prior = jnp.full(5, -jnp.log(5.0))
    eps = 0.1
    mh, mr, ah, mask = (np.asarray(v) for v in (feats.human_mode_action, feats.robot_mode_action, feats.human_action, feats.mask))
    for p in range(3):
        belief = log_prior
        prefix = np.zeros_like(mask)
        for s in np.flatnonzero(np.asarray(feats.participant) == p):
            for t in np.flatnonzero(mask[s]):
                belief = bam.belief_update(belief, grid, eps, int(mh[s, t]), int(mr[s, t]), int(ah[s, t]), num_actions=2)
                prefix[s, t] = True
                sub = feats._replace(mask=jnp.asarray(prefix & (np.asarray(feats.participant) == p)[:, None]))
                data = bm.count_data(bam.class_counts(sub), LAYOUT)
                _, log_post = conditional.grid_conditional_draws(key, jnp.array([eps]), data.rows, data.row_of_participant, LAYOUT, grid, log_prior)
                exact = np.exp(np.asarray(log_post)[0, int(data.row_of_participant[p])])
                np.testing.assert_allclose(np.exp(np.asarray(belief)), exact, atol=1e-6)


# --- NUTS against quadrature; coverage; SVI against NUTS --------------------------------------


def test_nuts_uniform_prior_agrees_with_quadrature_posterior(key):
    """``--alpha-prior uniform --eps 0.05 --k 3``, 40 participants x 3 sessions."""
    logs = study(key, jax.random.uniform(key, (40,)))
    post = fit(logs, TASK, k=3, alpha_prior="uniform", eps=0.05, progress=False, seed=1)
    got = post.posterior["alpha"].mean(("chain", "draw")).values
    exact = brute_posterior_mean(bam.features(logs, TASK, 3), 0.05)
    assert np.max(np.abs(got - exact)) < 0.02
    assert diagnostics(post)["rhat_max"]["alpha"] < 1.01


@pytest.fixture(scope="module")
def hierarchical_study():
    key = jax.random.PRNGKey(7)
    alpha = np.asarray(jax.random.beta(key, 1.5, 2.0, (60,)))
    logs = study(jax.random.PRNGKey(8), alpha)
    return logs, alpha, fit(logs, TASK, progress=False, seed=2)


def test_hierarchical_90_percent_intervals_cover_the_truth(hierarchical_study):
    logs, alpha, post = hierarchical_study
    lo, hi = (post.posterior["alpha"].quantile(q, ("chain", "draw")).values for q in (0.05, 0.95))
    coverage = np.mean((lo <= alpha) & (alpha <= hi))
    assert 0.8 <= coverage <= 1.0, coverage
    d = diagnostics(post)
    assert max(d["rhat_max"].values()) < 1.01 and min(d["ess_bulk_min"].values()) > 400 and d["divergences"] == 0


def test_svi_agrees_with_nuts(hierarchical_study):
    logs, _, nuts = hierarchical_study
    svi = fit(logs, TASK, method="svi", progress=False, seed=3, draws=1000)
    for name in ("alpha", "alpha_mean", "eps"):
        diff = np.abs(svi.posterior[name].mean(("chain", "draw")).values - nuts.posterior[name].mean(("chain", "draw")).values)
        assert np.max(diff) < 0.05, name
    assert svi.posterior["alpha"].shape == (1, 1000, 60)  # draws means draws
    assert svi["svi"]["loss"].dims == ("svi_step",) and svi["svi"].sizes["svi_step"] == 3000
    assert "r_hat" not in summary(svi) and svi.posterior.attrs["converged"] == 1


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_collapsed_and_per_step_posteriors_agree_within_mcse(hierarchical_study):
    """The per-step reference model (explicit alpha_i, one Categorical per step) and the collapsed one."""
    logs, _, collapsed = hierarchical_study
    steps = fit(logs, TASK, collapse=False, progress=False, seed=4, step_log_likelihood=False, prior_draws=0)
    assert steps.posterior.attrs["collapsed"] == 0
    a, b = summary(collapsed), summary(steps)
    for name in ["alpha_mean", "alpha_concentration", "eps"] + [f"alpha[{p}]" for p in logs.participant_ids]:
        se = np.hypot(a.loc[name, "mcse_mean"], b.loc[name, "mcse_mean"])
        assert abs(a.loc[name, "mean"] - b.loc[name, "mean"]) < 4 * se + 1e-3, (name, a.loc[name, "mean"], b.loc[name, "mean"], se)


# --- the InferenceData layout -----------------------------------------------------------------


@pytest.fixture(scope="module")
def small_fit():
    logs = study(jax.random.PRNGKey(5), jnp.array([0.2, 0.8]), sessions=2)
    return logs, fit(logs, TASK, chains=2, draws=50, warmup=50, progress=False)


def test_layout_and_netcdf_round_trip(tmp_path, small_fit):
    logs, post = small_fit
    path = tmp_path / "post.nc"
    post.to_netcdf(str(path))
    back = az.from_netcdf(str(path))
    assert back.posterior["alpha"].dims == ("chain", "draw", "participant")
    assert list(back.posterior["participant"].values) == list(logs.participant_ids)
    assert set(back.posterior.data_vars) == {"alpha", "eps", "alpha_mean", "alpha_concentration"}
    assert set(back.prior.data_vars) == set(back.posterior.data_vars)
    n_steps = int(logs.mask.sum())
    assert list(back.log_likelihood.data_vars) == ["human_action"]
    assert back.log_likelihood["human_action"].dims == ("chain", "draw", "participant")
    assert back.log_likelihood_steps["human_action"].shape == (2, 50, n_steps)
    assert back.log_likelihood_steps["step"].values[0] == f"{logs.session_ids[0]}/0"
    assert list(back.constant_data["human_action_label"].values) == ["cw", "ccw"]
    assert back.sample_stats["diverging"].dtype == bool and "energy" in back.sample_stats
    assert back.posterior.attrs["k"] == 3 and np.isnan(back.posterior.attrs["eps_fixed"])
    np.testing.assert_allclose(back.log_likelihood["human_action"].values, post.log_likelihood["human_action"].values)


def test_step_log_likelihoods_sum_to_the_participants_at_the_draws(small_fit):
    """At each draw, sum_t log p(a_t | alpha_i, eps) over i's steps equals i's counts . log p(alpha_i, eps)."""
    logs, post = small_fit
    per_step = post.log_likelihood_steps["human_action"].values  # [C, D, N]
    owner = post.constant_data["step_participant"].values
    counts = post.constant_data["class_counts"].values  # [P, C]
    alpha = post.posterior["alpha"].values
    eps = post.posterior["eps"].values
    for p, pid in enumerate(logs.participant_ids):
        total = per_step[..., owner == pid].sum(-1)
        lp = np.asarray(bam.class_log_probs(alpha[..., p], eps, 2))  # [C, D, classes]
        expected = (np.where(counts[p] > 0, counts[p] * lp, 0.0)).sum(-1)
        np.testing.assert_allclose(total, expected, rtol=1e-4, atol=1e-3)


def test_fixed_eps_has_no_eps_in_posterior(key):
    logs = study(key, jnp.array([0.2, 0.8]), sessions=2)
    post = fit(logs, TASK, alpha_prior="grid", eps=0.05, progress=False, chains=2, draws=100)
    assert set(post.posterior.data_vars) == {"alpha"}
    assert set(np.unique(post.posterior["alpha"].values)) <= set(bam.DEFAULT_ALPHA_GRID)


def test_vectorised_diagnostics_match_arviz(rng):
    x = rng.normal(size=(4, 300, 3)).cumsum(axis=1) * 0.1 + rng.normal(size=(4, 300, 3))
    x[..., 2] = np.round(x[..., 2])  # ties
    for i in range(3):
        assert abs(rhat(x)[i] - float(az.rhat(x[..., i]))) < 1e-10
        assert abs(ess_bulk(x)[i] - float(az.ess(x[..., i], method="bulk"))) < 1e-6


def test_summary_returns_arviz_columns_without_printing(capsys, small_fit):
    table = summary(small_fit[1])
    assert capsys.readouterr().out == "" and capsys.readouterr().err == ""
    assert list(table.columns) == ["mean", "sd", "hdi_3%", "hdi_97%", "mcse_mean", "mcse_sd", "ess_bulk", "ess_tail", "r_hat"]
    assert {"alpha_mean", "alpha_concentration", "eps"} <= set(table.index)
    assert not any(i.startswith("alpha[all") for i in table.index)


def test_summary_matches_arviz(small_fit):
    post = small_fit[1]
    ours = summary(post)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        theirs = az.summary(post, round_to="none")
    for col in ours.columns:
        np.testing.assert_allclose(ours[col].values, theirs.loc[ours.index, col].values, rtol=0.02, atol=2e-3, err_msg=col)
