"""The shared fit pipeline: eps = 0, ArviZ on saved fits, compiled-sampler reuse, honest diagnostics, options."""

import warnings

import arviz as az
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest
from scipy.special import betaln

from coadapt.errors import ConvergenceWarning, InputError
from coadapt.inference import fit, runners
from coadapt.models import bam
from coadapt.robots import fixed_robot
from coadapt.tasks import simulate, table_carrying

matplotlib.use("Agg")
TASK = table_carrying(max_steps=25)


def study(key, alpha, eps=0.05, sessions=3):
    params = bam.Params.create(alpha=jnp.asarray(alpha), eps=eps, preferred_mode=TASK.preferred_mode)
    logs, _ = simulate(TASK, fixed_robot(TASK), bam.human_policy(TASK, 3), params, key, sessions, 25)
    return logs


def own_and_robot_counts(post):
    """Per participant: steps where the modes disagree and the person kept their own / took the robot's."""
    counts = post.constant_data["class_counts"].values  # [P, 8]: class = (mh * 2 + mr) * 2 + a
    own = counts[:, (0 * 2 + 1) * 2 + 0] + counts[:, (1 * 2 + 0) * 2 + 1]
    robot = counts[:, (0 * 2 + 1) * 2 + 1] + counts[:, (1 * 2 + 0) * 2 + 0]
    return own, robot


@pytest.fixture(scope="module")
def noise_free():
    alpha = np.asarray(jax.random.uniform(jax.random.PRNGKey(11), (30,), minval=0.05, maxval=0.95))
    return study(jax.random.PRNGKey(12), alpha, eps=0.0)


def test_eps_zero_uniform_prior_is_the_exact_beta_posterior(noise_free):
    """eps = 0, alpha_i ~ U(0, 1): alpha_i | data ~ Beta(1 + robot, 1 + own) exactly (the NaN-gradient bug gave
    thousands of divergences and means 0.56 off)."""
    post = fit(noise_free, TASK, alpha_prior="uniform", eps=0.0, progress=False, seed=1)
    own, robot = own_and_robot_counts(post)
    exact = (1 + robot) / (2 + own + robot)
    got = post.posterior["alpha"].mean(("chain", "draw")).values
    assert np.max(np.abs(got - exact)) < 0.02
    assert int(post.sample_stats["diverging"].sum()) == 0
    assert post.posterior.attrs["converged"] == 1


def test_eps_zero_hierarchical_matches_a_quadrature_posterior(noise_free):
    """eps = 0 is conjugate given the population: p(mean, conc | data) on a 2-D grid of Beta-binomials."""
    post = fit(noise_free, TASK, eps=0.0, progress=False, seed=2)
    own, robot = own_and_robot_counts(post)
    mean = (np.arange(400) + 0.5) / 400
    log_c = np.linspace(np.log(5.0) - 6 * 1.2, np.log(5.0) + 6 * 1.2, 600)
    m, lc = np.meshgrid(mean, log_c, indexing="ij")
    a, b = m * np.exp(lc), (1 - m) * np.exp(lc)
    log_post = -0.5 * ((lc - np.log(5.0)) / 1.2) ** 2  # LogNormal prior in log space (Jacobian included)
    for o, r in zip(own, robot):
        log_post = log_post + betaln(a + r, b + o) - betaln(a, b)
    w = np.exp(log_post - log_post.max())
    w /= w.sum()
    exact_mean = float((w * m).sum())
    exact_alpha = [float((w * (a + r) / (a + b + r + o)).sum()) for o, r in zip(own, robot)]
    assert abs(float(post.posterior["alpha_mean"].mean()) - exact_mean) < 0.02
    got = post.posterior["alpha"].mean(("chain", "draw")).values
    assert np.max(np.abs(got - np.array(exact_alpha))) < 0.02
    assert int(post.sample_stats["diverging"].sum()) == 0


def test_eps_zero_per_step_reference_model_has_finite_gradients(noise_free):
    post = fit(noise_free, TASK, alpha_prior="uniform", eps=0.0, collapse=False, chains=2, draws=300, warmup=300,
               progress=False, prior_draws=0)
    assert int(post.sample_stats["diverging"].sum()) == 0
    own, robot = own_and_robot_counts(post)
    got = post.posterior["alpha"].mean(("chain", "draw")).values
    assert np.max(np.abs(got - (1 + robot) / (2 + own + robot))) < 0.05


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    logs = study(jax.random.PRNGKey(21), jax.random.uniform(jax.random.PRNGKey(22), (12,)))
    d = tmp_path_factory.mktemp("fits")
    paths = {}
    for k in (1, 3):
        post = fit(logs, TASK, k=k, chains=2, draws=300, warmup=300, progress=False, seed=k)
        paths[k] = d / f"k{k}.nc"
        post.to_netcdf(str(paths[k]))
    return logs, {k: az.from_netcdf(str(p)) for k, p in paths.items()}


def test_arviz_loo_and_compare_work_without_arguments(saved):
    _, fits = saved
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # 12 participants: some Pareto k may be high
        loo = az.loo(fits[3])
        table = az.compare({"k=1": fits[1], "k=3": fits[3]})
    assert loo.n_data_points == 12 and np.isfinite(loo.elpd_loo)
    assert list(table.index) and set(table.index) == {"k=1", "k=3"}


def test_arviz_bfmi_and_plot_energy_work(saved):
    _, fits = saved
    bfmi = az.bfmi(fits[3])
    assert bfmi.shape == (2,) and np.all(bfmi > 0.3)
    ax = az.plot_energy(fits[3])
    assert ax is not None
    matplotlib.pyplot.close("all")


def test_arviz_plot_dist_comparison_works(saved):
    _, fits = saved
    axes = az.plot_dist_comparison(fits[3], var_names=["alpha_mean", "eps"])
    assert np.size(axes) >= 2
    matplotlib.pyplot.close("all")


def test_second_fit_of_the_same_shapes_compiles_nothing(saved):
    logs, _ = saved
    other = study(jax.random.PRNGKey(23), jax.random.uniform(jax.random.PRNGKey(24), (12,)))
    fit(logs, TASK, chains=2, draws=100, warmup=100, progress=False, seed=5)
    programs = runners.num_programs()
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **kw: compiles.append(event) if event == "/jax/core/compile/backend_compile_duration" else None)
    try:
        fit(other, TASK, chains=2, draws=100, warmup=100, progress=False, seed=6)
    finally:
        jax.monitoring.clear_event_listeners()
    assert runners.num_programs() == programs
    assert len(compiles) <= 2, compiles  # at most tiny eager ops of new shapes; the sampler is reused


def test_a_fit_that_did_not_converge_warns_and_says_so(saved):
    logs, _ = saved
    with pytest.warns(ConvergenceWarning, match=r"did not converge: .*ess_bulk < 400"):
        post = fit(logs, TASK, chains=2, draws=30, warmup=30, progress=False)
    assert post.posterior.attrs["converged"] == 0


def test_method_specific_options_are_checked_at_the_entry_point(saved):
    logs, _ = saved
    with pytest.raises(InputError, match="chains: MCMC-only"):
        fit(logs, TASK, method="svi", chains=2)
    with pytest.raises(InputError, match="svi_steps: SVI-only"):
        fit(logs, TASK, svi_steps=100)
    with pytest.raises(InputError, match="alpha_grid"):
        fit(logs, TASK, alpha_prior="grid", alpha_grid=(0.0, 1.5))
    with pytest.raises(InputError, match="alpha_prior='flat' is not one of"):
        fit(logs, TASK, alpha_prior="flat")
    with pytest.raises(InputError, match="k=0"):
        fit(logs, TASK, k=0)


def test_progress_is_plain_lines_without_escape_codes_when_not_a_terminal():
    import io

    out = io.StringIO()
    bar = runners.Progress("bam nuts", 200, True, file=out)
    for _ in range(4):
        bar.update(50, "sample", "0 divergences")
    bar.close()
    text = out.getvalue()
    assert "\x1b" not in text and "\r" not in text
    assert text.count("\n") <= 5 and "bam nuts: sample 200/200" in text
