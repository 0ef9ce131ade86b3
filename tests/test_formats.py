"""File formats: Cassandra .pomdp and POMDPX read into / written from a MOMDP.

Hand-checked numbers for tiger and a rover POMDPX with a fully observed variable; exact
round trips on random MOMDPs; a brute-force finite-horizon value (enumerating every
belief reachable in three steps) that must agree between a MOMDP, its flattened POMDP and
the models read back from both formats; error messages that name the line or element.
"""

import os
import pathlib

import numpy as np
import pytest

from coadapt.planning.formats import (FormatError, flatten_momdp, read_model, read_pomdp, read_pomdpx,
                                      write_model, write_pomdp, write_pomdpx)
from coadapt.planning.formats.joint import hidden_or_identity
from coadapt.planning.momdp import MOMDP, validate_momdp

DATA = pathlib.Path(__file__).parent / "data"
FIELDS = MOMDP._fields[:9]


# -- helpers ------------------------------------------------------------------------------
def random_momdp(rng, x_n=3, a_n=2, k_n=2, y_n=2, o_n=2, hidden="per-branch", labels=True):
    """A random MOMDP obeying the contract: K distinct sorted successors, all branches live."""
    succ = np.stack([np.stack([np.sort(rng.choice(x_n, k_n, replace=False)) for _ in range(a_n)])
                     for _ in range(x_n)]).astype(np.int32)
    bp = rng.dirichlet(np.ones(k_n), size=(x_n, a_n, y_n)).transpose(0, 1, 3, 2)
    if hidden == "static":
        hid = None
    elif hidden == "shared":  # moves y the same way whichever branch is taken
        hid = np.repeat(rng.dirichlet(np.ones(y_n), size=(x_n, a_n, 1, y_n)), k_n, axis=2)
    else:
        hid = rng.dirichlet(np.ones(y_n), size=(x_n, a_n, k_n, y_n))
    m = MOMDP(successor=succ, branch_prob=bp, observation=rng.dirichlet(np.ones(o_n), size=(x_n, a_n, y_n)),
              reward=rng.normal(size=(x_n, a_n, y_n)), terminal=np.zeros(x_n, bool), discount=np.asarray(0.9),
              initial_state=np.asarray(1, np.int32), initial_belief=rng.dirichlet(np.ones(y_n)),
              hidden_transition=hid,
              state_labels=tuple(f"cell {i}" for i in range(x_n)) if labels else (),
              action_labels=("go", "stay") if labels and a_n == 2 else (),
              hidden_labels=tuple(f"alpha={j}" for j in range(y_n)) if labels else ())
    validate_momdp(m)
    return m


def brute_value(m, horizon):
    """Optimal ``horizon``-step value at the initial belief, enumerating all beliefs reached."""
    succ, bp, obs, rew = np.asarray(m.successor), np.asarray(m.branch_prob), np.asarray(m.observation), np.asarray(m.reward)
    hid, term, gamma = hidden_or_identity(m), np.asarray(m.terminal), float(m.discount)

    def v(x, b, h):
        if h == 0 or term[x]:
            return 0.0
        best = -np.inf
        for a in range(succ.shape[1]):
            q = float(b @ rew[x, a])
            for k in range(succ.shape[2]):
                x2 = succ[x, a, k]
                b2 = (b * bp[x, a, k]) @ hid[x, a, k]
                for o in range(obs.shape[3]):
                    joint = b2 * obs[x2, a, :, o]
                    p = joint.sum()
                    if p > 1e-14:
                        q += gamma * p * v(x2, joint / p, h - 1)
            best = max(best, q)
        return best

    return v(int(m.initial_state), np.asarray(m.initial_belief, np.float64), horizon)


def assert_same(m1, m2):
    for f in FIELDS:
        a, b = getattr(m1, f), getattr(m2, f)
        assert (a is None) == (b is None), f
        if a is not None:
            assert np.shape(a) == np.shape(b), f
            np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=1e-12, err_msg=f)


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


# -- Cassandra .pomdp ---------------------------------------------------------------------
def test_tiger_hand_checked():
    m = read_pomdp(DATA / "tiger.pomdp")
    validate_momdp(m)
    assert m.hidden_labels == ("tiger-left", "tiger-right")
    assert m.action_labels == ("listen", "open-left", "open-right")
    assert m.observation_labels == ("tiger-left", "tiger-right")
    assert float(m.discount) == 0.95
    assert m.successor.shape == (1, 3, 1) and not m.successor.any() and np.all(m.branch_prob == 1)
    np.testing.assert_array_equal(m.reward[0], [[-1, -1], [-100, 10], [10, -100]])
    np.testing.assert_array_equal(m.observation[0, 0], [[0.85, 0.15], [0.15, 0.85]])
    np.testing.assert_array_equal(m.observation[0, 1:], 0.5)
    np.testing.assert_array_equal(m.hidden_transition[0, 0, 0], np.eye(2))
    np.testing.assert_array_equal(m.hidden_transition[0, 1:, 0], 0.5)
    np.testing.assert_array_equal(m.initial_belief, [0.5, 0.5])
    assert m.initial_state == 0 and not m.terminal.any()
    # One step: listening (-1) beats opening blind (-45); two steps: listen, then open.
    assert brute_value(m, 1) == pytest.approx(-1.0)
    assert brute_value(m, 2) == pytest.approx(-1 + 0.95 * -1.0)


def test_wildcards_identity_uniform_counts_cost(tmp_path):
    text = """# counts, wildcards, all three forms, cost
discount: 0.5
values: cost
states: 3
actions: 2
observations: o1 o2
start include: 0 2
T: * identity
T: 1 : 2 uniform
T: 1 : 0
0.0 0.5 0.5
T: 0 : 1 : 1 0.0
T: 0 : 1 : 2 1.0
O: * uniform
O: 1 : 2 : o1 1.0
O: 1 : 2 : o2 0.0
O: 0
1 0
0 1
1 0   # a 3 x 2 matrix
R: * : * : * : * 1
R: 1 : 0 : 2 : o1 4
R: 0 : 2
1 2
3 4
5 6
"""
    m = read_pomdp(write(tmp_path, "forms.pomdp", text))
    validate_momdp(m)
    t = m.hidden_transition[0, :, 0]
    np.testing.assert_allclose(t[0], [[1, 0, 0], [0, 0, 1], [0, 0, 1]])
    np.testing.assert_allclose(t[1], [[0, 0.5, 0.5], [0, 1, 0], [1 / 3, 1 / 3, 1 / 3]])
    np.testing.assert_allclose(m.observation[0, 0], [[1, 0], [0, 1], [1, 0]])
    np.testing.assert_allclose(m.observation[0, 1], [[0.5, 0.5], [0.5, 0.5], [1, 0]])
    # cost c[a, s] = sum_{s', o} T O R, reward = -c (see the entries above).
    np.testing.assert_allclose(m.reward[0], [[-1, -1, -5], [-2.5, -1, -1]])
    np.testing.assert_allclose(m.initial_belief, [0.5, 0, 0.5])
    assert m.hidden_labels == () and m.action_labels == () and m.observation_labels == ("o1", "o2")


@pytest.mark.parametrize("start, belief", [("start: s1", [0, 1, 0]), ("start: 2", [0, 0, 1]),
                                           ("start: 0.2 0.3 0.5", [0.2, 0.3, 0.5]),
                                           ("start exclude: s0", [0, 0.5, 0.5]), ("", [1 / 3] * 3)])
def test_start_forms(tmp_path, start, belief):
    text = f"discount: 0.9\nstates: s0 s1 s2\nactions: 1\nobservations: 1\n{start}\nT: 0 identity\nO: 0 uniform\n"
    np.testing.assert_allclose(read_pomdp(write(tmp_path, "s.pomdp", text)).initial_belief, belief)


def test_pomdp_round_trip_tiger(tmp_path):
    m = read_pomdp(DATA / "tiger.pomdp")
    write_pomdp(m, tmp_path / "t.pomdp")
    m2 = read_pomdp(tmp_path / "t.pomdp")
    assert_same(m, m2)
    assert m2.hidden_labels == m.hidden_labels and m2.action_labels == m.action_labels


@pytest.mark.parametrize("hidden", ["per-branch", "static"])
def test_pomdp_round_trip_random_momdp(tmp_path, rng, hidden):
    m = random_momdp(rng, hidden=hidden)
    write_pomdp(m, tmp_path / "m.pomdp")
    back = read_pomdp(tmp_path / "m.pomdp")
    validate_momdp(back)
    assert_same(flatten_momdp(m), back)
    assert back.num_hidden == 6 and back.num_observations == 6
    assert back.hidden_labels[0] == "cell_0_alpha_0"  # labels made safe for the format
    assert os.listdir(tmp_path) == ["m.pomdp"]  # no temporary file left behind


# -- POMDPX -------------------------------------------------------------------------------
def test_rover_pomdpx_fully_observed_variable():
    m = read_pomdpx(DATA / "rover.pomdpx")
    validate_momdp(m)
    assert m.state_labels == ("s0", "s1", "s2") and m.hidden_labels == ("good", "bad")
    assert m.action_labels == ("west", "east", "sample", "check") and m.observation_labels == ("ok", "no")
    w, e, s, c = range(4)
    assert m.num_branches == 1
    np.testing.assert_array_equal(m.successor[:, :, 0], [[0, 1, 0, 0], [0, 2, 1, 1], [2, 2, 2, 2]])
    np.testing.assert_array_equal(m.branch_prob, 1.0)
    expect_h = np.broadcast_to(np.eye(2), (3, 4, 1, 2, 2)).copy()
    expect_h[0, s, 0] = [[0, 1], [0, 1]]  # sampling the rock makes it bad
    np.testing.assert_array_equal(m.hidden_transition, expect_h)
    np.testing.assert_array_equal(m.observation[0, c], [[0.9, 0.1], [0.1, 0.9]])
    np.testing.assert_array_equal(m.observation[1, c], [[0.7, 0.3], [0.3, 0.7]])
    np.testing.assert_array_equal(m.observation[:, :c], 0.5)
    expect_r = np.zeros((3, 4, 2))
    expect_r[0, w] = -5
    expect_r[1, e] = 10
    expect_r[0, s] = [10, -10]
    expect_r[1, s] = -100
    np.testing.assert_array_equal(m.reward, expect_r)  # two RewardVars, summed
    np.testing.assert_array_equal(m.terminal, [False, False, True])
    assert int(m.initial_state) == 1
    np.testing.assert_array_equal(m.initial_belief, [0.5, 0.5])
    assert float(m.discount) == 0.95


def test_pomdpx_product_variables_and_branches(tmp_path):
    """Two fully observed variables (X = 4) and a stochastic one: K = 2 branches, y static."""
    text = """<pomdpx><Discount>0.9</Discount><Variable>
  <StateVar vnamePrev="a0" vnameCurr="a1" fullyObs="true"><ValueEnum>p q</ValueEnum></StateVar>
  <StateVar vnamePrev="b0" vnameCurr="b1" fullyObs="true"><NumValues>2</NumValues></StateVar>
  <StateVar vnamePrev="h0" vnameCurr="h1"><ValueEnum>lo hi</ValueEnum></StateVar>
  <ActionVar vname="act"><NumValues>1</NumValues></ActionVar>
  <ObsVar vname="o"><NumValues>1</NumValues></ObsVar><RewardVar vname="r"/></Variable>
<InitialStateBelief>
  <CondProb><Var>a0</Var><Parent>null</Parent><Parameter><Entry><Instance>-</Instance><ProbTable>1 0</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>b0</Var><Parent>null</Parent><Parameter><Entry><Instance>-</Instance><ProbTable>0 1</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>h0</Var><Parent>null</Parent><Parameter><Entry><Instance>-</Instance><ProbTable>0.25 0.75</ProbTable></Entry></Parameter></CondProb>
</InitialStateBelief>
<StateTransitionFunction>
  <CondProb><Var>a1</Var><Parent>a0</Parent><Parameter><Entry><Instance>- -</Instance><ProbTable>identity</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>b1</Var><Parent>h0</Parent><Parameter><Entry><Instance>- -</Instance><ProbTable>0.9 0.1 0.2 0.8</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>h1</Var><Parent>h0</Parent><Parameter><Entry><Instance>- -</Instance><ProbTable>identity</ProbTable></Entry></Parameter></CondProb>
</StateTransitionFunction>
<ObsFunction><CondProb><Var>o</Var><Parent>act</Parent><Parameter><Entry><Instance>* -</Instance><ProbTable>1</ProbTable></Entry></Parameter></CondProb></ObsFunction>
<RewardFunction><Func><Var>r</Var><Parent>b1</Parent><Parameter><Entry><Instance>s1</Instance><ValueTable>2</ValueTable></Entry></Parameter></Func></RewardFunction>
</pomdpx>"""
    m = read_pomdpx(write(tmp_path, "prod.pomdpx", text))
    validate_momdp(m)
    assert m.state_labels == ("p_s0", "p_s1", "q_s0", "q_s1") and m.action_labels == ("a0",)
    assert m.num_branches == 2 and m.hidden_transition is None and int(m.initial_state) == 1
    np.testing.assert_array_equal(m.successor[0, 0], [0, 1])  # a stays p; b moves by h
    np.testing.assert_array_equal(m.successor[3, 0], [2, 3])
    np.testing.assert_allclose(m.branch_prob[0, 0], [[0.9, 0.2], [0.1, 0.8]])
    # Reward on the *next* b is averaged under the transition: 2 * P(b' = s1 | h).
    np.testing.assert_allclose(m.reward[:, 0], np.tile([0.2, 1.6], (4, 1)))


@pytest.mark.parametrize("hidden", ["per-branch", "shared", "static"])
def test_pomdpx_round_trip_random_momdp(tmp_path, rng, hidden):
    m = random_momdp(rng, hidden=hidden)
    write_pomdpx(m, tmp_path / "m.pomdpx")
    back = read_pomdpx(tmp_path / "m.pomdpx")
    validate_momdp(back)
    assert_same(m, back)
    assert back.state_labels == ("cell_0", "cell_1", "cell_2")
    assert os.listdir(tmp_path) == ["m.pomdpx"]


def test_pomdpx_round_trip_keeps_terminal_states(tmp_path, rng):
    m = random_momdp(rng, hidden="static")
    m = m._replace(terminal=np.array([False, False, True]))
    write_pomdpx(m, tmp_path / "t.pomdpx")
    back = read_pomdpx(tmp_path / "t.pomdpx")
    np.testing.assert_array_equal(back.terminal, m.terminal)
    assert brute_value(back, 3) == pytest.approx(brute_value(m, 3), abs=1e-10)


def test_one_observation_written_as_none(tmp_path, rng):
    m = random_momdp(rng, o_n=1, hidden="static")
    write_pomdpx(m, tmp_path / "m.pomdpx")
    assert "<ValueEnum>none</ValueEnum>" in (tmp_path / "m.pomdpx").read_text()
    assert read_pomdpx(tmp_path / "m.pomdpx").observation_labels == ("none",)


# -- equivalence by brute force -----------------------------------------------------------
@pytest.mark.parametrize("hidden", ["per-branch", "static"])
def test_values_agree_across_formats(tmp_path, rng, hidden):
    m = random_momdp(rng, hidden=hidden)
    m = m._replace(terminal=np.array([False, False, True]))
    write_pomdp(m, tmp_path / "m.pomdp")
    write_pomdpx(m, tmp_path / "m.pomdpx")
    ref = brute_value(m, 3)
    assert brute_value(flatten_momdp(m), 3) == pytest.approx(ref, abs=1e-10)
    assert brute_value(read_pomdp(tmp_path / "m.pomdp"), 3) == pytest.approx(ref, abs=1e-10)
    assert brute_value(read_pomdpx(tmp_path / "m.pomdpx"), 3) == pytest.approx(ref, abs=1e-10)


def test_tiger_pomdp_to_pomdpx_agrees(tmp_path):
    m = read_pomdp(DATA / "tiger.pomdp")
    write_model(m, tmp_path / "tiger.pomdpx", "pomdpx")
    back = read_model(tmp_path / "tiger.pomdpx")
    assert_same(m, back)
    assert brute_value(back, 4) == pytest.approx(brute_value(m, 4), abs=1e-10)
    assert read_model(DATA / "rover.pomdpx").num_states == 3
    with pytest.raises(ValueError, match="unknown format"):
        write_model(m, tmp_path / "x", "spudd")


# -- errors -------------------------------------------------------------------------------
TIGER = (DATA / "tiger.pomdp").read_text()


@pytest.mark.parametrize("old, new, message", [
    ("R: open-left : tiger-left : * : * -100", "R: open-left : tiger-middle : * : * -100",
     r"bad\.pomdp:35: unknown state 'tiger-middle'"),
    ("0.85 0.15\n0.15 0.85", "0.85 0.10\n0.15 0.85",
     r"bad\.pomdp:23: O row for action 'listen', end state 'tiger-left' sums to 0\.95, expected 1"),
    ("0.85 0.15\n0.15 0.85", "0.85 0.15\n0.15", r"bad\.pomdp:24: expected 4 numbers, got 3 before 'O'"),
    ("discount: 0.95", "", r"bad\.pomdp:\d+: missing 'discount:'"),
    ("discount: 0.95", "discount: 1.5", r"bad\.pomdp:6: discount must be in \[0, 1\)"),
    ("T: listen\nidentity", "T: listen : tiger-left identity", r"bad\.pomdp:14: 'identity' needs a square matrix"),
    ("T: listen\nidentity", "T: listen : 7 : 0 1.0", r"bad\.pomdp:14: state 7 out of range 0\.\.1"),
    ("T: listen\nidentity", "T: listen\n1.5 -0.5 0 1", r"bad\.pomdp:15: probability 1\.5 is outside \[0, 1\]"),
    ("start: uniform", "start: 0.5 0.4", r"bad\.pomdp:12: start probabilities sum to 0\.9, expected 1"),
    ("values: reward", "values: profit", r"bad\.pomdp:7: values must be 'reward' or 'cost', got 'profit'"),
    ("R: listen : * : * : * -1", "R: listen : * : * : * minus-one", r"bad\.pomdp:33: expected a number, got 'minus-one'"),
    ("T: listen\nidentity", "T: jump\nidentity", r"bad\.pomdp:14: unknown action 'jump'"),
])
def test_pomdp_errors_name_file_and_line(tmp_path, old, new, message):
    assert old in TIGER
    with pytest.raises(FormatError, match=message) as info:
        read_pomdp(write(tmp_path, "bad.pomdp", TIGER.replace(old, new, 1)))
    assert isinstance(info.value, ValueError)


def test_pomdp_missing_row(tmp_path):
    text = "discount: 0.9\nstates: 2\nactions: 1\nobservations: 1\nT: 0 : 0 : 0 1.0\nO: 0 uniform\n"
    with pytest.raises(FormatError, match=r"m\.pomdp: T row for action '0', start state '1' sums to 0, expected 1"):
        read_pomdp(write(tmp_path, "m.pomdp", text))


ROVER = (DATA / "rover.pomdpx").read_text()


@pytest.mark.parametrize("old, new, message", [
    ("<Instance>east - -</Instance><ProbTable>0 1 0  0 0 1  0 0 1</ProbTable>",
     "<Instance>east s1 -</Instance><ProbTable>0 1</ProbTable>",
     r"m\.pomdpx: <CondProb> for 'pos_1': instance 'east s1 -' has 2 values, expected 3"),
    ("<Instance>sample s0 * -</Instance>", "<Instance>sample s7 * -</Instance>",
     r"<CondProb> for 'rock_1': instance 'sample s7 \* -': unknown value 's7' of 'pos_0'"),
    ("<Instance>check s1 - -</Instance>", "<Instance>check s1 -</Instance>",
     r"<CondProb> for 'sense': instance 'check s1 -' names 3 values, expected 4 \(act pos_1 rock_1 sense\)"),
    ("<ProbTable>0.0 1.0</ProbTable>", "<ProbTable>0.5 0.4</ProbTable>",
     r"<CondProb> for 'rock_1': probabilities for 'sample s0 good' sum to 0\.9, expected 1"),
    ("<ProbTable>0 1 0</ProbTable>", "<ProbTable>0 0.5 0.5</ProbTable>",
     r"<InitialStateBelief>: the fully observed variables must start in one known state"),
    ('<Parameter type="TBL">\n        <Entry><Instance>sample s0 -',
     '<Parameter type="DD">\n        <Entry><Instance>sample s0 -',
     r"<Func> for 'r_sample': <Parameter type=\"DD\"> is not supported"),
    (ROVER[ROVER.index("  <ObsFunction>"):ROVER.index("  <RewardFunction>")], "",
     r"m\.pomdpx: <ObsFunction> has no <CondProb> for 'sense'"),
    ("<Parent>act pos_1 rock_1</Parent>", "<Parent>act pos_0 rock_1</Parent>",
     r"<CondProb> for 'sense': parent 'pos_0' is not allowed here"),
    ("<Parent>act pos_0</Parent>", "<Parent>act position</Parent>", r"<CondProb> for 'pos_1': unknown parent 'position'"),
    ("<ValueTable>10 -10</ValueTable>", "<ValueTable>ten -10</ValueTable>",
     r"<Func> for 'r_sample': instance 'sample s0 -': 'ten' is not a number"),
    ("<NumValues>3</NumValues>", "<NumValues>three</NumValues>",
     r"<StateVar> 'pos_1': <NumValues> 'three' is not an integer"),
    ("</Variable>", "</Variabel>", r"m\.pomdpx:\d+: not well-formed XML"),
])
def test_pomdpx_errors_name_element(tmp_path, old, new, message):
    assert old in ROVER
    with pytest.raises(FormatError, match=message):
        read_pomdpx(write(tmp_path, "m.pomdpx", ROVER.replace(old, new, 1)))


@pytest.mark.parametrize("hidden", ["per-branch", "shared"])
def test_pomdpx_round_trip_sparse_hidden_moves(tmp_path, rng, hidden):
    # permutation moves of y (RockSample's sampling is one): written one entry per non-zero
    m = random_momdp(rng, hidden=hidden)
    x_n, a_n, k_n, y_n = m.hidden_transition.shape[:4]
    perms = np.eye(y_n)[np.stack([rng.permutation(y_n) for _ in range(x_n * a_n * (1 if hidden == "shared" else k_n))])]
    perms = perms.reshape(x_n, a_n, -1, y_n, y_n)
    m = m._replace(hidden_transition=np.broadcast_to(perms, m.hidden_transition.shape).copy())
    m = m._replace(hidden_transition=np.where(np.arange(a_n)[None, :, None, None, None] == 0, np.eye(y_n),
                                              m.hidden_transition))  # action 0 leaves y as it is: 'identity'
    write_pomdpx(m, tmp_path / "m.pomdpx")
    text = (tmp_path / "m.pomdpx").read_text()
    assert "identity" in text
    assert_same(m, read_pomdpx(tmp_path / "m.pomdpx"))


def test_pomdpx_round_trip_rocksample(tmp_path):
    from coadapt.planning.classic import rocksample_momdp

    m = rocksample_momdp(4, 3)
    write_pomdpx(m, tmp_path / "rs.pomdpx")
    assert_same(m, read_pomdpx(tmp_path / "rs.pomdpx"))


def test_pomdp_rows_rounded_to_six_digits_are_read_and_renormalised(tmp_path):
    text = TIGER.replace("0.85 0.15\n0.15 0.85", "0.850001 0.15\n0.15 0.850001")
    assert text != TIGER
    m = read_pomdp(write(tmp_path, "r.pomdp", text))
    np.testing.assert_allclose(np.asarray(m.observation).sum(-1), 1.0, rtol=0, atol=1e-12)
    with pytest.raises(FormatError, match="sums to 1.0001"):
        read_pomdp(write(tmp_path, "bad.pomdp", TIGER.replace("0.85 0.15\n0.15 0.85", "0.8501 0.15\n0.15 0.85")))
