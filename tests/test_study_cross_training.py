"""Cross-training vs reward assignment (cross-training paper Secs. IV-V) with simulated trainers.

Sarsa(lambda) against two updates written out by hand and a NumPy twin; the episode kernel
against a replay of its own episode; the trainers' tables; and the study's claims:
cross-training reaches a consistent person's policy within three rounds with a falling
entropy rate, reward assignment ends lower with the intervals apart, and the entropy
rate rises when people change strategy after convergence.
"""

import json

import jax
import numpy as np
import pytest

from coadapt.errors import InputError
from coadapt.robots.reward_assignment import (SarsaParams, SarsaState, Teacher, greedy, initial_state, play_episodes,
                                              sarsa_lambda)
from coadapt.studies import trainers as tr
from coadapt.studies.cross_training import cross_training_study, strategy_change, train
from coadapt.tasks import decisions, get_task

P = 18  # the study's default: one compiled episode program for the file


@pytest.fixture(scope="module")
def drill():
    task = get_task("place-and-drill")
    return task, decisions(task)


@pytest.fixture(scope="module")
def study():
    return cross_training_study(participants=P, seed=0)


# ------------------------------------------------------------------ Sarsa(lambda) by hand


def test_two_sarsa_lambda_updates_by_hand():
    alpha, lam, gamma = 0.3, 0.9, 0.9
    s = SarsaState(q=np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.0]], np.float32), trace=np.zeros((3, 2), np.float32))
    # step 1: (z=0, a=1) rewarded +1, then z=1 where a'=0 (Q = 0.5)
    # delta = 1 + 0.9 * 0.5 - 0 = 1.45; e[0,1] = 1; Q[0,1] = 0.3 * 1.45 = 0.435; e <- 0.81 e
    s = sarsa_lambda(s, 0, 1, 1.0, gamma, 1, 0, alpha, lam)
    np.testing.assert_allclose(s.q, [[0.0, 0.435], [0.5, 0.0], [0.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(s.trace, [[0.0, 0.81], [0.0, 0.0], [0.0, 0.0]], atol=1e-6)
    # step 2: (z=1, a=0) rewarded -1, into a terminal state (discount 0)
    # delta = -1 + 0 - 0.5 = -1.5; e[1,0] = 1; Q[1,0] = 0.5 - 0.45 = 0.05; Q[0,1] = 0.435 - 0.3 * 1.5 * 0.81 = 0.0705
    s = sarsa_lambda(s, 1, 0, -1.0, 0.0, 2, 0, alpha, lam)
    np.testing.assert_allclose(s.q, [[0.0, 0.0705], [0.05, 0.0], [0.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(s.trace, 0.0, atol=1e-7)


def _sarsa_numpy(q, steps, alpha, lam):
    q, e = np.array(q, np.float64), np.zeros_like(q, np.float64)
    for z, a, r, g, z2, a2 in steps:
        delta = r + g * q[z2, a2] - q[z, a]
        e[z, a] += 1
        q += alpha * delta * e
        e *= g * lam
    return q


def test_sarsa_lambda_matches_a_numpy_twin_jitted_and_vmapped(rng):
    q0 = rng.normal(size=(2, 5, 3))
    steps = [[(int(rng.integers(5)), int(rng.integers(3)), float(rng.choice([-1, 0, 1])), 0.9, int(rng.integers(5)),
               int(rng.integers(3))) for _ in range(12)] for _ in range(2)]
    arrays = np.asarray(steps, np.float64)  # [2, 12, 6]

    def run(q, rows):
        s = SarsaState(q=q, trace=jax.numpy.zeros_like(q))
        for t in range(rows.shape[0]):
            z, a, r, g, z2, a2 = (rows[t, i] for i in range(6))
            s = sarsa_lambda(s, z.astype(int), a.astype(int), r, g, z2.astype(int), a2.astype(int), 0.3, 0.9)
        return s.q

    got = jax.vmap(run)(q0.astype(np.float32), arrays.astype(np.float32))
    for b in range(2):
        np.testing.assert_allclose(got[b], _sarsa_numpy(q0[b], steps[b], 0.3, 0.9), atol=1e-4)


def test_the_episode_kernel_learns_as_its_own_episode_replayed(drill):
    """Greedy a' from the values before the update, the opening neither rewarded nor learned from."""
    task, d = drill
    people = tr.make_trainers([0, 1], [[0, 1, 2], [2, 0, 1]], neutral=0.3, future=0.3)
    placing, robot = tr.preferences(d, people.kind, people.order)
    teacher = Teacher(tr.human_probs(d, placing, people.slip), tr.feedback_probs(d, robot, people.neutral, people.future))
    q0 = np.random.default_rng(0).normal(size=(2, d.num_states, 4)).astype(np.float32)
    after, ep = play_episodes(d, initial_state(q0), teacher, jax.random.PRNGKey(1), r=5.0, learn=True)
    for p in range(2):
        s = initial_state(q0[p])
        z, a, h, rew, mask = (np.asarray(v[p]) for v in ep)
        assert z[0] == d.start and rew[0] == 0.0 and set(np.unique(rew[mask])) <= {-5.0, 0.0, 5.0}
        for t in np.flatnonzero(mask)[1:]:
            z2 = int(d.successor[z[t], a[t], h[t]])
            a2 = int(greedy(s.q, d.robot_valid)[z2])
            assert t + 1 >= len(z) or not mask[t + 1] or (z[t + 1], a[t + 1]) == (z2, a2)
            s = sarsa_lambda(s, int(z[t]), int(a[t]), float(rew[t]), 0.0 if d.terminal[z2] else 0.9, z2, a2, 0.3, 0.9)
        np.testing.assert_allclose(after.q[p], s.q, atol=1e-4)
    compiled = play_episodes.jitted._cache_size()
    fixed, _ = play_episodes(d, initial_state(q0 + 1.0), teacher, jax.random.PRNGKey(1), learn=False)
    np.testing.assert_array_equal(fixed.q, q0 + 1.0)
    assert play_episodes.jitted._cache_size() == compiled  # learning is traced: one program plays and learns


def test_bad_input_is_an_input_error(drill):
    task, d = drill
    with pytest.raises(InputError, match="q"):
        play_episodes(d, initial_state(np.zeros((d.num_states, 4))), Teacher(np.zeros(1), np.zeros(1)), jax.random.PRNGKey(0))
    with pytest.raises(InputError, match="alpha"):
        q = np.zeros((1, d.num_states, 4))
        play_episodes(d, initial_state(q), Teacher(np.zeros((1, d.num_states, 4, 4)), np.zeros((1, d.num_states, 4, 3))),
                      jax.random.PRNGKey(0), params=SarsaParams(alpha=0.0))
    with pytest.raises(InputError, match="condition"):
        train(tr.make_trainers([0], [[0, 1, 2]]), "clicker", jax.random.PRNGKey(0))
    with pytest.raises(InputError, match="permutations"):
        tr.make_trainers([0], [[0, 0, 2]])
    with pytest.raises(InputError, match="neutral"):
        tr.make_trainers([0], [[0, 1, 2]], neutral=1.5)
    with pytest.raises(InputError, match="participants"):
        cross_training_study(participants=1)
    with pytest.raises(InputError, match="rounds"):
        train(tr.make_trainers([0], [[0, 1, 2]]), "cross-training", jax.random.PRNGKey(0), rounds=0)
    with pytest.raises(InputError, match="change_round"):
        strategy_change(participants=2, rounds=3, change_round=0)


# ------------------------------------------------------------------ the trainers


def test_trainers_tables(drill):
    task, d = drill
    people = tr.make_trainers([0, 1], [[0, 1, 2], [2, 1, 0]], neutral=0.25, future=0.5, slip=0.1)
    placing, robot = tr.preferences(d, people.kind, people.order)
    notes = tr.annotations(task, d, people.kind, people.order)
    acts = [[task.robot_actions[a] for a in row[:n]] for row, n in zip(notes.robot_action, notes.lengths)]
    assert acts == [["drill_A", "drill_B", "drill_C"], ["wait", "wait", "wait", "drill_C", "drill_B", "drill_A"]]
    live = ~np.asarray(d.terminal)
    hp = tr.human_probs(d, placing, people.slip)
    np.testing.assert_allclose(hp.sum(axis=-1)[:, live], 1.0)
    assert (hp[:, ~np.asarray(d.human_valid)] == 0).all()
    fb = tr.feedback_probs(d, robot, people.neutral, people.future)
    np.testing.assert_allclose(fb.sum(axis=-1), 1.0)
    z = d.labels.index("EEE|place_C")  # the safe C-B-A person wants a wait; drilling C is a drill (encouraged)
    assert fb[1, z, 3].tolist() == [0.0, 0.25, 0.75] and fb[1, z, 2].tolist() == [0.25, 0.25, 0.5]
    changed = people._replace(change_round=np.array([1, -1]), new_order=np.array([[2, 1, 0], [2, 1, 0]]))
    assert tr.strategy(changed, 0)[1][0].tolist() == [0, 1, 2] and tr.strategy(changed, 1)[1][0].tolist() == [2, 1, 0]


# ------------------------------------------------------------------ the study's claims


def test_study_json_is_spec_9(study):
    out = json.loads(json.dumps(study, allow_nan=False))   # no NaN or inf: valid JSON
    for name in ("cross-training", "reward-assignment"):
        assert set(out["similarity"][name]) >= {"mean", "ci95"} and len(out["similarity"][name]["ci95"]) == 2
        assert len(out["entropy_rate"][name]) == 3
        for mean, (lo, hi) in zip(out["similarity_per_round"][name], out["similarity_per_round_ci95"][name]):
            assert lo <= mean <= hi
        assert set(out["task"][name]) == {"robot_idle_steps", "human_idle_steps", "concurrent_steps"}
    assert out["paper"] == {"cross-training": 0.96, "reward-assignment": 0.75}


def test_cross_training_converges_within_three_rounds_and_its_entropy_rate_falls(study):
    assert study["similarity"]["cross-training"]["mean"] >= 0.9
    rates = [study["entropy_rate_initial"]["cross-training"], *study["entropy_rate"]["cross-training"]]
    assert all(b < a for a, b in zip(rates, rates[1:])), rates


def test_reward_assignment_ends_lower_with_intervals_apart(study):
    ct, ra = study["similarity"]["cross-training"], study["similarity"]["reward-assignment"]
    assert ra["mean"] < ct["mean"] and ra["ci95"][1] < ct["ci95"][0], (ct, ra)


def test_the_entropy_rate_rises_after_a_strategy_change(study):
    change = study["strategy_change"]
    k = change["change_round"]
    consistent, changed = change["consistent"], change["changed"]
    assert all(b < a for a, b in zip(consistent, consistent[1:]))  # consistent people: it keeps falling
    assert changed[:k] == consistent[:k]  # the same people, the same random numbers until the change
    assert changed[k] > changed[k - 1] and change["rise"]["ci95"][0] > 0


def test_a_consistent_person_is_learned_in_three_rounds_and_the_failure_modes_slow_sarsa():
    people = tr.draw_trainers(np.random.default_rng(7), P)
    ct = train(people, "cross-training", jax.random.PRNGKey(7), rounds=3)
    assert ct["similarity"][:, -1].mean() >= 0.9
    assert (ct["entropy_rate"][:, -1] < ct["entropy_rate_initial"]).all()
    clean = train(people, "reward-assignment", jax.random.PRNGKey(7), rounds=3)
    noisy = train(people._replace(neutral=np.full(P, 0.4), future=np.full(P, 0.4)), "reward-assignment",
                  jax.random.PRNGKey(7), rounds=3)
    assert noisy["similarity"][:, -1].mean() < clean["similarity"][:, -1].mean()


# ------------------------------------------------------------------ the command line


def test_coadapt_study_cross_training_json_and_table(capsys):
    from coadapt.cli import main

    assert main(["study", "cross-training", "--participants", "2", "--seed", "1", "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"similarity", "entropy_rate", "paper", "task", "strategy_change"} <= set(out)
    assert set(out["similarity"]) == set(out["entropy_rate"]) == {"cross-training", "reward-assignment"}
    assert out["paper"] == {"cross-training": 0.96, "reward-assignment": 0.75}
    assert out["settings"]["participants"] == 2 and out["settings"]["seed"] == 1
    assert main(["study", "cross-training", "--participants", "2", "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "similarity: mean"
    assert lines[2].split()[0] == "cross-training" and lines[2].endswith("0.960")
    assert lines[3].split()[0] == "reward-assignment" and lines[3].endswith("0.750")
    assert main(["study", "cross-training", "--participants", "1", "--quiet"]) == 2
    assert "participants must be at least 2" in capsys.readouterr().err
