"""The default table-carrying MOMDP survives export to POMDPX (SARSOP's format) unchanged."""

import numpy as np

from coadapt.planning import bam_momdp, solve
from coadapt.planning.formats import read_pomdpx, write_pomdpx
from coadapt.tasks import table_carrying


def test_default_bam_momdp_pomdpx_round_trip_is_identical(tmp_path):
    m = bam_momdp(table_carrying(), k=3, alpha_grid=(0, 0.25, 0.5, 0.75, 1), eps=0.05)
    path = tmp_path / "table.pomdpx"
    write_pomdpx(m, path)
    back = read_pomdpx(path)
    for field in ("successor", "branch_prob", "observation", "reward", "terminal", "initial_belief"):
        a, b = np.asarray(getattr(m, field)), np.asarray(getattr(back, field))
        assert a.shape == b.shape, field
        np.testing.assert_allclose(b, a, atol=1e-6, err_msg=field)
    assert int(back.initial_state) == int(m.initial_state)
    assert np.isclose(float(back.discount), float(m.discount))
    assert back.hidden_transition is None
    assert back.num_states == 541
    # and it solves to the same value
    s1, s2 = solve(m, progress=False), solve(back, progress=False)
    assert abs(s1.value - s2.value) < 1e-5 and abs(s1.upper_bound - s2.upper_bound) < 1e-5
