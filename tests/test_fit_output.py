"""The fit's output plan, thinning, the refusal before sampling, and the streamed write.

A fit written to a file block by block must hold exactly what the in-memory fit holds
(same seed, same blocks), read back with `arviz.from_netcdf`, leave nothing half-written
when refused, and a fit refused for memory must be refused before any sampling.
"""

import importlib
import os
import time
import warnings

import arviz as az
import jax
import numpy as np
import pytest

from coadapt.errors import ConvergenceWarning, InputError
from coadapt.inference import fit, output, summary
from coadapt.models import bam
from coadapt.robots import fixed_robot
from coadapt.tasks import simulate, table_carrying

summary_mod = importlib.import_module("coadapt.inference.summary")
TASK = table_carrying(max_steps=12)
FAST = dict(chains=2, draws=60, warmup=60, progress=False, seed=3)


@pytest.fixture(scope="module")
def logs():
    params = bam.Params.create(alpha=np.linspace(0.1, 0.9, 12), eps=0.05)
    sessions, _ = simulate(TASK, fixed_robot(TASK), bam.human_policy(TASK, 3), params, jax.random.PRNGKey(1), 2, 12)
    return sessions


def _quiet(f, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return f(*a, **k)


def test_auto_plan_thins_only_past_the_budget_and_counts_bytes():
    small = output.plan_output(participants=10_000, steps=350_000, chains=4, draws=1000)
    assert (small.thin, small.kept, small.prior_draws, small.step_log_likelihood) == (1, 1000, 1000, False)
    big = output.plan_output(participants=100_000, steps=3_500_000, chains=4, draws=1000)
    assert (big.thin, big.kept, big.prior_draws) == (2, 500, 200)
    assert big.group_bytes["posterior"] == 4 * 4 * 500 * 100_000 == big.group_bytes["log_likelihood"]
    streamed = output.plan_output(participants=100_000, steps=3_500_000, chains=4, draws=1000, streamed=True)
    assert streamed.peak_bytes < big.peak_bytes - sum(big.group_bytes.values())
    assert output.plan_output(participants=100, steps=3000, chains=4, draws=1000, thin=3).kept == 334
    with pytest.raises(InputError, match="thin=0"):
        output.plan_output(participants=100, steps=3000, chains=4, draws=1000, thin=0)


def test_refusal_says_how_much_and_what_makes_it_fit():
    plan = output.plan_output(participants=1_000_000, steps=35_000_000, chains=4, draws=1000, thin=1,
                              memory_limit=40 * output.GB)
    with pytest.raises(output.OutputTooLarge) as err:
        output.check_plan(plan, {"thin": "--thin ", "out": "--out "})
    text = str(err.value)
    assert "needs about" in text and "40.0 GB" in text and "nothing was sampled" in text
    assert "--out POST.nc" in text and "--thin " in text


def test_a_refused_fit_samples_nothing_and_writes_nothing(logs, tmp_path):
    out = tmp_path / "post.nc"
    start = time.perf_counter()
    with pytest.raises(output.OutputTooLarge):
        fit(logs, TASK, out=str(out), memory_limit=10 * 2**20, **FAST)
    assert time.perf_counter() - start < 5  # before features and sampling (no compilation)
    assert not os.listdir(tmp_path)


def test_streamed_fit_holds_what_the_memory_fit_holds(logs, tmp_path, monkeypatch):
    monkeypatch.setattr(output, "BLOCK_BYTES", 4 * 12 * 2 * 7)  # 7 draws per block: many blocks, one cut across chains
    mem = _quiet(fit, logs, TASK, **FAST)
    path = tmp_path / "post.nc"
    streamed = _quiet(fit, logs, TASK, out=str(path), **FAST)
    assert sorted(os.listdir(tmp_path)) == ["post.nc"]
    again = az.from_netcdf(path)
    for idata in (streamed, again):
        assert set(idata.groups()) == set(mem.groups())
        for group in mem.groups():
            for name, var in mem[group].data_vars.items():
                np.testing.assert_array_equal(idata[group][name].values, var.values, err_msg=f"{group}/{name}")
                assert idata[group][name].dims == var.dims
        assert idata.posterior.attrs["converged"] == mem.posterior.attrs["converged"]
    assert list(again.posterior["participant"].values) == list(logs.participant_ids)
    assert mem.posterior["alpha"].dtype == np.float32 and mem.log_likelihood["human_action"].dtype == np.float32
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Pareto k with 60 draws
        assert az.loo(again).n_data_points == 12  # the participant log-likelihood is ArviZ's LOO unit


def test_blocks_do_not_change_the_answer_beyond_monte_carlo(logs, monkeypatch):
    one = _quiet(fit, logs, TASK, **FAST)
    monkeypatch.setattr(output, "BLOCK_BYTES", 4 * 12 * 2 * 5)
    many = _quiet(fit, logs, TASK, **FAST)
    np.testing.assert_array_equal(one.posterior["eps"].values, many.posterior["eps"].values)  # sampled: the same
    a, b = one.posterior["alpha"].values, many.posterior["alpha"].values  # drawn per block: other draws
    assert not np.array_equal(a, b)
    np.testing.assert_allclose(a.mean((0, 1)), b.mean((0, 1)), atol=0.08)


def test_thinning_keeps_every_nth_draw(logs):
    full = _quiet(fit, logs, TASK, step_log_likelihood=False, **FAST)
    thin = _quiet(fit, logs, TASK, thin=3, step_log_likelihood=False, **FAST)
    assert thin.posterior.sizes["draw"] == 20 and thin.posterior.attrs["thin"] == 3
    np.testing.assert_array_equal(thin.posterior["eps"].values, full.posterior["eps"].values[:, ::3])
    np.testing.assert_array_equal(thin.sample_stats["lp"].values, full.sample_stats["lp"].values[:, ::3])
    assert "log_likelihood_steps" not in thin.groups()


def test_prior_draws_option(logs):
    post = _quiet(fit, logs, TASK, prior_draws=7, step_log_likelihood=False, **FAST)
    assert post.prior.sizes["draw"] == 7 and post.prior["alpha"].shape[-1] == 12
    assert "prior" not in _quiet(fit, logs, TASK, prior_draws=0, **FAST).groups()


@pytest.fixture(scope="module")
def fitted(logs):
    post = _quiet(fit, logs, TASK, **FAST)
    return post, summary(post)


@pytest.mark.parametrize("chunk,read", [(None, None), (2, 5), (3, 3)])
def test_chunked_summary_is_the_whole_summary(fitted, monkeypatch, chunk, read):
    post, whole = fitted
    per = post.posterior.sizes["chain"] * post.posterior.sizes["draw"]
    if chunk is None:
        monkeypatch.setattr(summary_mod, "CHUNK_VALUES", 250)  # a few participants per chunk
    else:  # participants summarised `chunk` at a time, read `read` at a time (not a multiple: the last chunk of a read is short)
        monkeypatch.setattr(summary_mod, "CHUNK_VALUES", chunk * per)
        monkeypatch.setattr(summary_mod, "READ_VALUES", read * per)
        monkeypatch.setattr(summary_mod, "FILE_CHUNK", 1)
    summary_mod._TABLES.clear()
    chunked = summary(post)
    assert list(chunked.index) == list(whole.index)
    np.testing.assert_allclose(chunked.values, whole.values, rtol=1e-12)


@pytest.mark.slow  # two fits of each model, about 35 s each
@pytest.mark.parametrize("model,task_name,options", [("habit", "recipe", {}), ("types", "place-and-drill", {})])
def test_other_models_stream_the_same(tmp_path, model, task_name, options):
    from coadapt.tasks import get_task

    task = get_task(task_name)
    if model == "habit":
        from coadapt.models import habit

        study = habit.simulate_study(task, jax.random.PRNGKey(0), np.array([0.2, 0.5, 0.8, 0.4]), solo_sessions=2,
                                     joint_sessions=2)
        sessions = study.sessions
    else:
        from coadapt.tasks.drill import simulate_demonstrations

        sessions, _ = simulate_demonstrations(task, ["efficient", "safe"] * 3, jax.random.PRNGKey(0), 2)
    mem = _quiet(fit, sessions, task, model, **FAST, **options)
    streamed = _quiet(fit, sessions, task, model, out=str(tmp_path / "p.nc"), **FAST, **options)
    for group in mem.groups():
        for name, var in mem[group].data_vars.items():
            check = np.testing.assert_allclose if var.dtype.kind == "f" else np.testing.assert_array_equal
            check(streamed[group][name].values, var.values, err_msg=f"{group}/{name}")


def test_long_text_is_stored_as_characters_and_reads_back(logs, tmp_path, monkeypatch):
    import h5py

    monkeypatch.setattr(output, "TEXT_AS_CHARACTERS", 1)  # every string variable, as for millions of steps
    mem = _quiet(fit, logs, TASK, **FAST)
    path = tmp_path / "p.nc"
    streamed = _quiet(fit, logs, TASK, out=str(path), **FAST)
    with h5py.File(path, "r") as f:
        assert f["constant_data/step_session"].dtype.kind == "S"  # fixed-width: opened lazily
    for name in ("step_session", "step_participant"):
        np.testing.assert_array_equal(streamed.constant_data[name].values.astype(str),
                                      mem.constant_data[name].values.astype(str))


def test_prior_alphas_are_beta_draws_given_the_population(logs):
    from scipy import stats

    post = _quiet(fit, logs, TASK, prior_draws=300, step_log_likelihood=False, **FAST)
    prior = post.prior
    mean = prior["alpha_mean"].values.reshape(-1, 1)
    conc = prior["alpha_concentration"].values.reshape(-1, 1)
    alpha = prior["alpha"].values.reshape(mean.shape[0], -1)
    # the randomised PIT (uniform if alpha_i ~ Beta(a, b)) over each value's float32 rounding interval: with
    # small concentrations many draws round to exactly 0 or 1
    x = alpha.astype(np.float64)
    lo = (x + np.nextafter(alpha, np.float32(0))) / 2
    hi = (x + np.nextafter(alpha, np.float32(1))) / 2
    w = np.random.default_rng(0).uniform(size=x.shape)

    def pit(m, c):
        cdf_lo, cdf_hi = stats.beta.cdf(np.where(x > 0, lo, 0), m * c, (1 - m) * c), stats.beta.cdf(
            np.where(x < 1, hi, 1), m * c, (1 - m) * c)
        return (cdf_lo + w * (cdf_hi - cdf_lo)).reshape(-1)

    assert stats.kstest(pit(mean, conc), "uniform").pvalue > 1e-3
    assert stats.kstest(pit(np.roll(mean, 1), np.roll(conc, 1)), "uniform").pvalue < 1e-6  # their own population draw
