"""The oscillation pilot (BAM paper Sec. VII-C) in simulation: k = 1 misreads dancing people, k = 3 does not."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.errors import InputError
from coadapt.studies import oscillation as osc


@pytest.fixture(scope="module")
def study():
    return osc.oscillation_study(participants=300, seed=2)


def test_json_is_spec_9(study):
    assert set(study["misread"]) == {"1", "3"}
    assert study["paper"] == {"1": 0.23}
    for cell in study["misread"].values():
        lo, hi = cell["ci95"]
        assert 0.0 <= lo <= cell["share"] <= hi <= 1.0 and cell["n"] == 300


def test_json_has_no_nan_or_infinity(study):
    json.dumps(study, allow_nan=False)


def test_memory_one_misreads_far_more_often(study):
    one, three = study["misread"]["1"], study["misread"]["3"]
    assert one["ci95"][0] > three["ci95"][1]
    assert one["share"] >= 3 * three["share"]


def test_without_stepping_aside_nobody_is_misread():
    out = osc.oscillation_study(participants=300, seed=2, switch=0.0)   # plain stubbornness: no dance
    assert out["misread"]["1"]["share"] == 0.0 and out["misread"]["3"]["share"] == 0.0


def test_the_dance_of_the_paper_is_read_as_adaptive_by_k1_only():
    from coadapt.logs import sessions_from_arrays
    from coadapt.tasks import table_carrying

    task = table_carrying()
    # robot cw (0), person ccw (1); then both step aside; then both step back -- twice
    robot = [0, 0, 1, 0, 0, 1, 0]
    person = [1, 1, 0, 1, 1, 0, 1]
    s = sessions_from_arrays([[4] * 7], [robot], [person], [[True] * 7], [0], task)
    grid = np.array([0.0, 1.0])
    one = osc.grid_posterior(s, task, k=1, eps=0.05, alpha_grid=grid)[0]
    three = osc.grid_posterior(s, task, k=3, eps=0.05, alpha_grid=grid)[0]
    assert one[1] > 0.5 > three[1]


def test_grid_posterior_matches_the_per_step_likelihood():
    from coadapt.models import bam
    from coadapt.logs import sessions_from_arrays
    from coadapt.tasks import table_carrying

    task = table_carrying()
    rng = np.random.default_rng(0)
    r, h = rng.integers(0, 2, (2, 3, 9))
    s = sessions_from_arrays(np.full((3, 9), 4), r, h, np.ones((3, 9), bool), [0, 1, 2], task)
    grid = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    feats = bam.features(s, task, k=3)
    by_hand = np.stack([np.asarray(bam.log_likelihood_steps(jnp.full(3, a), 0.1, feats)).sum(1) for a in grid], 1)
    expected = np.asarray(jax.nn.softmax(by_hand, axis=1))
    np.testing.assert_allclose(osc.grid_posterior(s, task, k=3, eps=0.1, alpha_grid=grid), expected, atol=1e-5)


@pytest.mark.parametrize("kwargs", [{"participants": 0}, {"switch": 1.5}, {"eps": 0.0}, {"memories": (0,)}])
def test_bad_input_is_refused(kwargs):
    with pytest.raises(InputError):
        osc.oscillation_study(**kwargs)
