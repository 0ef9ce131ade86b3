"""``fit(..., shard=True)`` of the types mixture: the participants' counts split over the two host
devices of conftest, padded with zero-count participants for the sampler only (17 participants on
2 devices), give the unsharded log-density, gradient and posterior, and the hooks' outputs have
the real participants; BAM and the habit blend still split their features (their hooks read
them sharded), and a sharded habit fit gives the unsharded draws. BAM's sharded hooks:
tests/test_shard.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import PartitionSpec
from numpyro.infer.util import potential_energy

from coadapt.errors import InputError
from coadapt.inference import fit, shard
from coadapt.inference.fit import _shard
from coadapt.models import get_model, habit as hb, types_hooks
from coadapt.pytrees import join_static, split_static
from coadapt.tasks import get_task, simulate_demonstrations

TASK = get_task("place-and-drill")
# no prior group: the types prior hook runs numpyro's Predictive eagerly (~12 s)
KW = dict(num_types=2, chains=2, draws=60, warmup=60, seed=1, progress=False, prior_draws=0)


@pytest.fixture(scope="module")
def study():
    assert jax.device_count() == 2  # conftest: two host devices
    people = ["efficient", "safe"] * 8 + ["efficient"]  # 17: odd, so the sampler's counts are padded
    return simulate_demonstrations(TASK, people, jax.random.PRNGKey(11), 3, deviation=0.05)


@pytest.fixture(scope="module")
def parts(study):
    logs, _ = study
    spec = get_model("types")
    opts = spec.resolve({"num_types": 2})
    data = spec.features(logs, TASK, **opts)
    return spec, opts, data, _shard(spec, data, opts)


@pytest.fixture(scope="module")
def sharded_fit(study):
    logs, _ = study
    return fit(logs, TASK, "types", shard=True, **KW)


def test_shard_data_pads_with_zero_rows_only_when_asked():
    from typing import NamedTuple

    class D(NamedTuple):
        rows: np.ndarray
        scale: np.ndarray

    d = D(np.ones((3, 2)), np.ones(3))
    with pytest.raises(InputError, match="3 rows do not split over 2 devices"):
        shard.shard_data(d, ("rows",), shard.data_mesh())
    p = shard.shard_data(d, ("rows",), shard.data_mesh(), pad=True)
    assert p.rows.shape == (4, 2) and np.asarray(p.rows).tolist() == [[1, 1]] * 3 + [[0, 0]]
    assert len(p.rows.sharding.device_set) == 2 and p.scale.shape == (3,)
    assert p.scale.sharding.spec == PartitionSpec()  # replicated


def test_the_sampler_gets_padded_sharded_counts_and_the_hooks_the_real_ones(parts):
    _, _, data, (hooks, sampled) = parts
    assert hooks is data and data.counts.start.shape[0] == 17 and not shard.is_sharded(hooks)
    for name in ("start", "transitions", "sequences"):
        leaf = getattr(sampled.counts, name)
        assert leaf.shape[0] == 18 and len(leaf.sharding.device_set) == 2, name
        np.testing.assert_array_equal(np.asarray(leaf)[:17], getattr(data.counts, name).astype(np.float32))
        assert not np.asarray(leaf)[17:].any(), name
    assert sampled.counts.num_tokens == data.counts.num_tokens
    assert sampled.active.sharding.spec == PartitionSpec()


def _energy(data):
    """``point -> (potential energy, gradient)`` of the types model on ``data``, jitted (eagerly: ~25 s)."""
    arrays, static = split_static(data)
    grad = jax.jit(jax.value_and_grad(
        lambda a, p: potential_energy(types_hooks.model, (join_static(a, static),), {}, p), argnums=1))
    return lambda point: grad(arrays, point)


def test_padded_sharded_log_density_and_gradient_equal_the_unsharded(parts):
    _, opts, data, (_, sampled) = parts
    init = types_hooks.init(0, data, 3, **opts)  # three points near hard EM, apart
    plain, split = _energy(data), _energy(sampled)
    for c in range(3):
        point = {k: v[c] for k, v in init.items()}
        (v0, g0), (v1, g1) = plain(point), split(point)
        np.testing.assert_allclose(float(v1), float(v0), rtol=1e-5)
        for k in g0:
            np.testing.assert_allclose(np.asarray(g1[k]), np.asarray(g0[k]), rtol=1e-5,
                                       atol=1e-5 * float(jnp.max(jnp.abs(g0[k]))))


def test_a_sharded_fit_has_the_real_participants(study, sharded_fit):
    logs, truth = study
    post = sharded_fit
    assert post.posterior["type_probs"].shape == (2, 60, 17, 2)
    assert list(post.posterior["participant"].values) == list(logs.participant_ids)
    assert post.log_likelihood["demonstrations"].shape == (2, 60, 17)
    tokens = post.posterior.sizes["token"]
    assert post.observed_data["start_counts"].shape == (17, tokens)
    assert post.observed_data["transition_counts"].shape == (17, tokens, tokens)
    assert np.isfinite(post.log_likelihood["demonstrations"].values).all()
    assigned = post.posterior["type_probs"].mean(("chain", "draw")).values.argmax(axis=1)
    pairs = set(zip(assigned.tolist(), np.asarray(truth.type).tolist()))
    assert len(pairs) == 2 and len({a for a, _ in pairs}) == 2  # the true types, up to their labels
    assert int(post.sample_stats["diverging"].sum()) == 0


@pytest.mark.slow  # a second NUTS compilation (~25 s on two loaded cores)
def test_a_sharded_fit_has_the_unsharded_posterior(study, sharded_fit):
    logs, _ = study
    plain = fit(logs, TASK, "types", **KW)
    for name, tol in (("weights", 0.08), ("type_probs", 0.05), ("start", 0.05), ("transition", 0.06)):
        a = plain.posterior[name].mean(("chain", "draw")).values
        b = sharded_fit.posterior[name].mean(("chain", "draw")).values
        assert a.shape == b.shape and np.abs(a - b).max() < tol, (name, np.abs(a - b).max())
    a, b = plain.log_likelihood["demonstrations"], sharded_fit.log_likelihood["demonstrations"]
    np.testing.assert_allclose(b.mean(("chain", "draw")).values, a.mean(("chain", "draw")).values, rtol=0.05)


def test_bam_and_habit_still_shard_their_features_for_the_hooks_too():
    from coadapt.logs import sessions_from_arrays
    from coadapt.tasks import table_carrying

    assert not get_model("bam").shard_pad and not get_model("habit").shard_pad and get_model("types").shard_pad
    task = table_carrying()
    logs = sessions_from_arrays([[4, 5, 4], [4, 5, 5]], [[0, 1, 0], [1, 1, 0]], [[1, 0, 0], [0, 1, 1]],
                                [[True] * 3] * 2, [0, 1], task)
    spec = get_model("bam")
    opts = spec.resolve({})
    hooks, sampled = _shard(spec, spec.features(logs, task, **opts), opts)
    assert sampled is None  # the sampler takes sampler_data of the split features, as before
    for path in spec.sharded_fields:
        leaf = getattr(hooks.counts, path.split(".")[1])
        assert leaf.sharding.spec == PartitionSpec("data") and len(leaf.sharding.device_set) == 2, path


@pytest.fixture(scope="module")
def habit_study():
    task = get_task("recipe")
    st = hb.simulate_study(task, jax.random.PRNGKey(3), np.array([0.1, 0.5, 0.9, 0.7]), eps=0.1, solo_sessions=3,
                           joint_sessions=4)
    return task, st.sessions


@pytest.mark.slow  # the study and two exact habit fits (~45 s on two loaded cores)
def test_a_sharded_habit_fit_gives_the_unsharded_draws(habit_study):
    task, sessions = habit_study
    kw = dict(eta_prior="uniform", eps=0.1, progress=False, draws=200, chains=2, prior_draws=10)
    plain = fit(sessions, task, model="habit", **kw)
    split = fit(sessions, task, model="habit", shard=True, **kw)
    assert split.posterior.attrs["method"] == "exact"
    np.testing.assert_allclose(split.posterior["eta"].values, plain.posterior["eta"].values, atol=1e-4)
    np.testing.assert_allclose(split.log_likelihood["human_action"].values, plain.log_likelihood["human_action"].values,
                               rtol=1e-4)
