"""The robot's decision states: they replay logged sessions, and live branches stay distinct."""

import jax
import numpy as np
import pytest

from coadapt.tasks import decision_steps, decisions, get_task, simulate_demonstrations


@pytest.fixture(scope="module")
def drill():
    task = get_task("place-and-drill")
    return task, decisions(task)


def test_successors_replay_simulated_demonstrations(drill):
    task, d = drill
    logs, truth = simulate_demonstrations(task, ["efficient", "safe"] * 5, jax.random.PRNGKey(3), 3, deviation=0.2)
    z, r, h, mask = decision_steps(d, logs)
    # every masked-in step goes where the log goes next
    for s in range(logs.num_sessions):
        n = int(logs.mask[s].sum())
        assert mask[s, : n + 1].all() == bool(task.terminal[truth.final_state[s]])
        for t in range(n):  # decision step t -> the decision state of logged step t
            nxt = d.successor[z[s, t], r[s, t], h[s, t]]
            assert d.state[nxt] == logs.state[s, t] and d.human[nxt] == logs.human_action[s, t]
            assert d.human_valid[z[s, t], r[s, t], h[s, t]] and d.robot_valid[z[s, t], r[s, t]]
        # the opening leads to the first logged state; the task's reward sits on each step
        assert d.reward[z[s, 0], r[s, 0]].max() == 0
        for t in range(n):
            zz = z[s, t + 1]
            assert np.all(d.reward[zz, r[s, t + 1]] == task.reward[logs.state[s, t], logs.robot_action[s, t], logs.human_action[s, t]])


def test_live_branches_have_distinct_successors(drill):
    _, d = drill
    for zi in range(d.num_states):
        for ri in range(d.successor.shape[1]):
            live = d.successor[zi, ri][d.human_valid[zi, ri]]
            assert len(live) >= 1 and len(set(live.tolist())) == len(live)


def test_terminal_states_and_opening(drill):
    task, d = drill
    assert d.terminal.sum() == len(task.human_actions)  # DDD with each human action
    assert d.robot_valid[d.start].tolist() == [False, False, False, True]
    assert not d.terminal[d.start] and d.state[d.start] == -1


def test_simultaneous_task_is_its_world_states():
    task = get_task("table-carrying")
    d = decisions(task)
    assert d.num_states == task.num_states and not d.human_first
    assert np.array_equal(d.successor, task.next_state) and np.array_equal(d.reward, task.reward)
