"""RockSample and Tag builders against their published definitions, by hand."""

import numpy as np
import pytest

from coadapt.planning import validate_momdp
from coadapt.planning.classic import ROCKSAMPLE_7_8, rocksample_momdp, tag_cells, tag_momdp, tag_start_weights


def small_rocksample():
    return rocksample_momdp(4, 2, rocks=[(1, 1), (3, 2)], start=(0, 1))


@pytest.mark.parametrize("make", [small_rocksample, lambda: rocksample_momdp(5, 3), tag_momdp])
def test_tables_are_valid_stochastic_matrices(make):
    m = make()
    validate_momdp(m)  # shapes, rows summing to one, distinct live successors
    for table in (m.branch_prob, m.observation, m.hidden_transition):
        assert np.all(np.asarray(table) >= 0)


def test_rocksample_7_8_is_the_standard_instance():
    m = rocksample_momdp(7, 8)
    assert (m.num_states, m.num_hidden, m.num_actions, m.num_observations) == (50, 256, 13, 3)
    assert int(m.initial_state) == 3 * 7 + 0 and np.allclose(m.initial_belief, 1 / 256)
    assert m.state_labels[int(m.initial_state)] == "r3c0"
    c, r = ROCKSAMPLE_7_8[0]
    assert m.hidden_labels[1] == "GBBBBBBB"  # bit 0: rock 0 good


def test_rocksample_moves_exit_and_sampling_by_hand():
    m = small_rocksample()  # n = 4: x = row * 4 + column; exit = 16
    succ, r, t = np.asarray(m.successor), np.asarray(m.reward), np.asarray(m.hidden_transition)
    north, east, south, west, sample = range(5)
    x = 1 * 4 + 0  # (column 0, row 1)
    assert succ[x, north, 0] == 2 * 4 + 0 and succ[x, east, 0] == 1 * 4 + 1 and succ[x, south, 0] == 0
    assert succ[x, west, 0] == x and np.all(r[x, west] == 0)  # off the west edge: no move, no reward
    edge = 2 * 4 + 3
    assert succ[edge, east, 0] == 16 and np.all(r[edge, east] == 10.0) and bool(m.terminal[16])
    rock0 = 1 * 4 + 1  # rock 0 at (1, 1)
    assert list(r[rock0, sample]) == [-10.0, 10.0, -10.0, 10.0]  # y = bits (rock1, rock0)
    assert t[rock0, sample, 0, 3, 2] == 1.0 and t[rock0, sample, 0, 2, 2] == 1.0  # sampled: rock 0 becomes bad
    assert np.all(r[0, sample] == 0) and np.allclose(t[0, sample, 0], np.eye(4))  # no rock here


def test_rocksample_sensor_by_hand():
    m = small_rocksample()
    obs = np.asarray(m.observation)
    check0, check1 = 5, 6
    at_rock = 1 * 4 + 1
    assert np.allclose(obs[at_rock, check0, 1], [0.0, 1.0, 0.0])  # y = 1: rock 0 good -> "good" for sure
    x = 1 * 4 + 0  # distance 1 from rock 0; sqrt(2^2 + 1^2) from rock 1 at (3, 2)
    eff0 = 0.5 * (1 + 2 ** (-1 / 20))
    eff1 = 0.5 * (1 + 2 ** (-np.sqrt(10) / 20))
    assert np.allclose(obs[x, check0, 1], [0, eff0, 1 - eff0]) and np.allclose(obs[x, check0, 0], [0, 1 - eff0, eff0])
    assert np.allclose(obs[x, check1, 2], [0, eff1, 1 - eff1])  # y = 2: rock 1 good
    assert np.allclose(obs[x, 0, :, 0], 1.0)  # moves see nothing


def test_tag_map_moves_and_rewards_by_hand():
    m = tag_momdp(start=3)
    cells = tag_cells()
    assert len(cells) == 29 and cells[:3] == [(0, 5), (0, 6), (0, 7)] and cells[9] == (3, 0)
    idx = {c: i for i, c in enumerate(cells)}
    succ, r, bp = np.asarray(m.successor), np.asarray(m.reward), np.asarray(m.branch_prob)
    north, south, east, west, tag = range(5)
    x = idx[(3, 0)]
    assert succ[x, north, 0] == x and succ[x, east, 0] == idx[(3, 1)] and succ[x, south, 0] == idx[(4, 0)]
    assert np.all(r[x, north] == -1.0)
    assert r[x, tag, x] == 10.0 and r[x, tag, idx[(4, 9)]] == -10.0
    assert succ[x, tag, 0] == 29 and bp[x, tag, 0, x] == 1.0 and bp[x, tag, 1, x] == 0.0 and bp[x, tag, 1, 0] == 1.0
    assert bool(m.terminal[29]) and int(m.initial_state) == 3
    obs = np.asarray(m.observation)
    assert obs[x, north, x, 1] == 1.0 and obs[x, north, idx[(4, 9)], 0] == 1.0  # seen only in the same cell
    assert np.isclose(tag_start_weights().sum(), 1.0) and tag_start_weights()[29] == 0.0


def test_tag_opponent_moves_away_by_hand():
    m = tag_momdp()
    cells = tag_cells()
    idx = {c: i for i, c in enumerate(cells)}
    t = np.asarray(m.hidden_transition)
    robot = idx[(3, 0)]
    corner = t[robot, 0, 0, idx[(4, 9)]]  # away is east and south: both walls, so it stays
    assert corner[idx[(4, 9)]] == pytest.approx(1.0)
    level = t[robot, 0, 0, idx[(3, 5)]]  # east 0.4; level by rows: north and south 0.2 each; stays 0.2
    want = {idx[(3, 6)]: 0.4, idx[(2, 5)]: 0.2, idx[(4, 5)]: 0.2, idx[(3, 5)]: 0.2}
    assert {int(i): round(float(p), 6) for i, p in enumerate(level) if p > 0} == want
    top = t[idx[(4, 5)], 0, 0, idx[(0, 6)]]  # robot below-left: away east (0, 7) and north (wall: stays)
    assert {int(i): round(float(p), 6) for i, p in enumerate(top) if p > 0} == {idx[(0, 7)]: 0.4, idx[(0, 6)]: 0.6}
