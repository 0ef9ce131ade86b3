"""NUTS on log densities too large for float32 rounding (a sum over a million observations)."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from coadapt.inference.runners import X64_LOG_DENSITY, chain_method, needs_float64, run_nuts


def _normal_mean(data):
    x = numpyro.sample("x", dist.Normal(0.0, 10.0))
    numpyro.factor("obs", jnp.sum(data["m"] * dist.Normal(x, 1.0).log_prob(data["y"])))


def _data(rng, weight):
    y = rng.normal(0.3, 1.0, 4096).astype(np.float32)
    m = np.full(4096, weight, np.float32)
    precision = m.sum() + 0.01  # the conjugate posterior: prior N(0, 10^2), unit-variance observations
    return {"y": jnp.asarray(y), "m": jnp.asarray(m)}, (m * y).sum() / precision, precision**-0.5


def test_a_million_observations_sample_in_float64_and_match_the_conjugate_posterior(rng):
    # |log density| ~ 1.4e6: in float32 its rounding noise (~0.4) made NUTS run 1000-step trees and
    # return half the posterior sd; auto precision must notice and get the exact answer
    data, mean, sd = _data(rng, 250.0)
    d = run_nuts(_normal_mean, jax.random.PRNGKey(1), data, chains=2, draws=400, warmup=400, progress=False)
    x = d.samples["x"]
    assert d.precision == "float64" and x.dtype == np.float32
    assert abs(x.mean() - mean) < 0.25 * sd
    assert 0.85 < x.std() / sd < 1.15
    assert d.stats["n_steps"].mean() < 10


def test_small_log_densities_stay_in_float32(rng):
    # two host devices and two chains: the one-chain-per-device (pmap) path, on data of two arrays
    assert chain_method(2) == "parallel"
    data, mean, sd = _data(rng, 0.1)
    d = run_nuts(_normal_mean, jax.random.PRNGKey(1), data, chains=2, draws=200, warmup=200, progress=False)
    assert d.precision == "float32" and not jax.config.jax_enable_x64
    assert abs(d.samples["x"].mean() - mean) < 0.5 * sd


def test_the_threshold_is_where_float32_noise_reaches_a_twentieth():
    assert not needs_float64(X64_LOG_DENSITY) and needs_float64(-1.01 * X64_LOG_DENSITY)
    assert not needs_float64(np.nan)


def test_fit_records_the_precision_and_refuses_it_for_svi(key):
    import pytest

    from coadapt.errors import InputError
    from coadapt.inference import fit, settings
    from coadapt.models import bam
    from coadapt.robots import fixed_robot
    from coadapt.tasks import simulate, table_carrying

    task = table_carrying()
    params = bam.Params.create(alpha=[0.2, 0.5, 0.8], eps=0.05)
    logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), params, key, 3)
    post = fit(logs, task, chains=2, draws=200, warmup=200, precision="float64", progress=False, prior_draws=0)
    assert post.posterior.attrs["sampler_precision"] == "float64"
    assert post.posterior["alpha_mean"].dtype == np.float32 and not jax.config.jax_enable_x64
    with pytest.raises(InputError, match="MCMC-only"):
        settings("svi", precision="float64")
    with pytest.raises(InputError, match="precision='half'"):
        settings("nuts", precision="half")
