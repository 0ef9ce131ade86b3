"""The papers' baseline on the papers' task: hard EM + BIC on simulated place-and-drill studies."""

import jax
import numpy as np
import pytest

from coadapt.models import types_data, types_em
from coadapt.tasks import get_task, simulate_demonstrations


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hard_em_finds_two_types_in_a_thesis_like_study(seed):
    """18 participants x 3 demonstrations, two types, random hole orders, 5% deviations (thesis Sec. 5.6)."""
    task = get_task("place-and-drill")
    types = np.repeat([0, 1], 9)
    logs, truth = simulate_demonstrations(task, types, jax.random.PRNGKey(seed), num_demonstrations=3, deviation=0.05)
    counts = types_data.joint_counts(logs, task)
    best, bics = types_em.select_num_types(counts, k_max=4, seed=seed)
    assert best.num_types == 2 and max(bics, key=bics.get) == 2
    a = np.asarray(best.assignment)
    assert max(np.mean(a == types), np.mean(a == 1 - types)) >= 0.965
