"""Count rows sharded over host devices give the unsharded answers (run in a subprocess with 4 devices)."""

import json
import os
import subprocess
import sys

import pytest

SCRIPT = r'''
import json, sys, warnings
import jax, jax.numpy as jnp, numpy as np
from coadapt.errors import ConvergenceWarning
from coadapt.inference import fit, shard
from coadapt.inference.runners import prototype
from coadapt.models import bam, get_model
from coadapt.models import bam_hooks
from coadapt.robots import fixed_robot
from coadapt.tasks import simulate, table_carrying
from numpyro.infer.util import log_density
warnings.simplefilter("ignore", ConvergenceWarning)
assert jax.device_count() == 4
task = table_carrying(max_steps=12)
params = bam.Params.create(alpha=np.linspace(0.05, 0.95, 40), eps=0.05)
logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), params, jax.random.PRNGKey(2), 2, 12)
spec = get_model("bam")
opts = spec.resolve({})
data = spec.features(logs, task, **opts)
split = shard.shard_data(data, spec.sharded_fields, shard.data_mesh())
out = {"sharded": shard.is_sharded(split), "rows": int(data.counts.rows.shape[0]),
       "devices": len(split.counts.rows.sharding.device_set)}
point = {"alpha_mean": 0.4, "alpha_concentration": 3.0, "eps": 0.07}
def lp(d, p):
    return log_density(bam_hooks.numpyro_model, (d,), {}, p)[0]
grad = jax.value_and_grad(lp, argnums=1)
(v0, g0), (v1, g1) = grad(data, point), grad(split, point)
out["value"] = [float(v0), float(v1)]
out["grad"] = [[float(g0[k]), float(g1[k])] for k in sorted(point)]
draws = {k: jnp.full((64,), v, jnp.float32) for k, v in point.items()}
a0 = bam_hooks.complete(jax.random.PRNGKey(5), data, draws, 64)["alpha"]
a1 = bam_hooks.complete(jax.random.PRNGKey(5), split, draws, 64)["alpha"]
out["alpha_max_diff"] = float(jnp.max(jnp.abs(a0 - a1)))
ll0 = bam_hooks.log_likelihood(data, {**draws, "alpha": a0})
ll1 = bam_hooks.log_likelihood(split, {**draws, "alpha": a1})
out["ll_max_diff"] = float(jnp.max(jnp.abs(ll0 - ll1)))
if sys.argv[-1] == "fit":
    post = fit(logs, task, shard=True, chains=2, draws=40, warmup=40, progress=False, prior_draws=10)
    out["fit_alpha_shape"] = list(post.posterior["alpha"].shape)
    out["fit_finite"] = bool(np.isfinite(post.posterior["eps"].values).all())
print(json.dumps(out))
'''


def _run(*args):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    run = subprocess.run([sys.executable, "-c", SCRIPT, *args], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def result():
    return _run()


def test_rows_are_split_over_the_devices(result):
    assert result["sharded"] and result["devices"] == 4 and result["rows"] % 4 == 0


def test_sharded_log_density_and_gradient_equal_the_unsharded(result):
    a, b = result["value"]
    assert abs(a - b) <= 1e-4 * abs(a)
    for g0, g1 in result["grad"]:
        assert abs(g0 - g1) <= 1e-4 * max(1.0, abs(g0))


def test_sharded_conditional_draws_and_participant_log_likelihood(result):
    assert result["alpha_max_diff"] < 1e-4 and result["ll_max_diff"] < 1e-3


@pytest.mark.slow
def test_a_sharded_fit_runs_end_to_end():
    result = _run("fit")
    assert result["fit_alpha_shape"] == [2, 40, 40] and result["fit_finite"]
