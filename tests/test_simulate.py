"""The simulator: policies as pytrees (no recompilation for fresh ones), user-written
policies, the import-order home of Fixed and Follow, and impossible observations."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import coadapt.robots
import coadapt.tasks
from coadapt.errors import ImpossibleObservation
from coadapt.models import bam
from coadapt.planning import bam_momdp, fixed_policy, grid_policy, qmdp_policy, replay_beliefs, solution_policy, solve
from coadapt.planning.builders import tiger_momdp
from coadapt.robots import mutual_robot
from coadapt.tasks import RobotPolicy, rollout, simulate, table_carrying, task_arrays
from coadapt.tasks.robots import fixed_robot, follow_robot
from coadapt.pytrees import join_static, split_static

TASK = table_carrying()


@pytest.fixture(scope="module")
def planned():
    """The BAM MOMDP (eps = 0.05) and its solution."""
    m = bam_momdp(TASK)
    return m, solve(m, progress=False)


@pytest.fixture(scope="module")
def planned_eps0():
    """A robot's model that says people never slip (eps = 0)."""
    m = bam_momdp(TASK, eps=0.0)
    return m, solve(m, progress=False)


def people(alpha, eps):
    return bam.Params.create(alpha=alpha, eps=eps, preferred_mode=TASK.preferred_mode)


def test_fixed_and_follow_live_in_tasks_and_are_re_exported():
    assert coadapt.robots.fixed_robot is fixed_robot is coadapt.tasks.fixed_robot
    assert coadapt.robots.follow_robot is follow_robot is coadapt.tasks.follow_robot


@pytest.mark.parametrize("make_robot", ["fixed", "follow", "mutual"])
def test_fresh_policies_of_the_same_shapes_do_not_recompile(make_robot, planned, key):
    m, sol = planned
    make = {"fixed": lambda: fixed_robot(TASK), "follow": lambda: follow_robot(TASK),
            "mutual": lambda: mutual_robot(TASK, sol, m)}[make_robot]
    params = people([0.2, 0.9], 0.05)
    first, out1 = simulate(TASK, make(), bam.human_policy(TASK, k=3), params, key, num_sessions=2)
    size = rollout.jitted._cache_size()
    second, out2 = simulate(TASK, make(), bam.human_policy(TASK, k=3), params, key, num_sessions=2)
    assert rollout.jitted._cache_size() == size
    np.testing.assert_array_equal(first.human_action, second.human_action)
    # the history length k is a shape (the empty history is a leaf), not a closure
    assert jax.tree_util.tree_structure(bam.human_policy(TASK, k=2)) == jax.tree_util.tree_structure(bam.human_policy(TASK, k=3))


def test_fresh_planner_policies_do_not_recompile_a_jitted_caller(planned):
    m, sol = planned
    calls = []

    @jax.jit
    def act(policy, state):
        calls.append(1)  # runs once per compilation
        return policy.act(state, 0)

    for make in (lambda: solution_policy(sol, m), lambda: qmdp_policy(m), lambda: fixed_policy(m, np.zeros(m.num_states, int))):
        before = len(calls)
        for _ in range(2):
            pol = make()
            assert all(isinstance(leaf, jax.Array) for leaf in jax.tree_util.tree_leaves(pol))
            assert int(act(pol, pol.init())) == int(pol.act(pol.init(), 0))
        assert len(calls) == before + 1


def test_grid_policy_keeps_its_resolution_static():
    m = tiger_momdp()
    sols = [solve(m, resolution=r, progress=False, method="grid") for r in (6, 6, 8)]
    defs = [jax.tree_util.tree_structure(grid_policy(s, m)) for s in sols]
    assert defs[0] == defs[1] != defs[2]
    pol = grid_policy(sols[0], m)
    assert int(jax.jit(lambda p, s: p.act(s, 0))(pol, pol.init())) == int(pol.act(pol.init(), 0))


def test_user_written_policies_with_closures_still_work(key):
    actions = jnp.asarray(TASK.robot_mode_action[TASK.mode_index("goal1")])
    closure_robot = RobotPolicy(
        init=lambda key: jnp.zeros((), jnp.int32),
        start=lambda s: s,
        act=lambda s, x, key: actions[x],
        update=lambda s, x, a_r, a_h: s,
    )
    params = people([0.0, 1.0], 0.1)
    _, mine = simulate(TASK, closure_robot, bam.human_policy(TASK, 3), params, key, 2)
    _, builtin = simulate(TASK, fixed_robot(TASK), bam.human_policy(TASK, 3), params, key, 2)
    np.testing.assert_array_equal(mine.human_action, builtin.human_action)
    assert not np.asarray(mine.impossible).any()


def test_split_static_round_trip():
    tree = {"f": abs, "n": 3, "a": jnp.arange(3), "b": np.ones(2), "none": None}
    arrays, static = split_static(tree)
    assert len(arrays) == 2
    back = join_static(arrays, static)
    assert back["f"] is abs and back["n"] == 3 and back["none"] is None
    np.testing.assert_array_equal(back["a"], tree["a"])
    assert hash(static) == hash(split_static({**tree, "a": jnp.zeros(3)})[1])


def test_robot_that_believes_nobody_slips_meets_a_sloppy_person(planned_eps0, key):
    m, sol = planned_eps0
    robot = mutual_robot(TASK, sol, m, carry_belief=False)
    params = people([0.0, 0.5, 1.0], 0.3)
    with pytest.raises(ImpossibleObservation, match=r"participant \d+ \(p\d+\), session \d+ \(p\d+-s\d+\), step \d+") as err:
        simulate(TASK, robot, bam.human_policy(TASK, 3), params, key, num_sessions=3)
    p, s, t = (int(v) for v in re.search(r"participant (\d+).*session (\d+).*step (\d+)", str(err.value)).groups())
    # the step named is the first whose human action the robot's model rules out: replaying
    # that session through the planner's policy fails at the same step, and not before
    out = rollout(task_arrays(TASK), robot, bam.human_policy(TASK, 3), params, key, 3, TASK.max_steps)
    assert np.asarray(out.impossible)[:p].sum() == 0 and np.asarray(out.impossible)[p, :s].sum() == 0
    a_r, a_h = np.asarray(out.robot_action)[p, s], np.asarray(out.human_action)[p, s]
    pol = solution_policy(sol, m)
    with pytest.raises(ImpossibleObservation, match=rf"^step {t}:"):
        replay_beliefs(pol, m, a_r[: t + 1], a_h[: t + 1])
    assert replay_beliefs(pol, m, a_r[:t], a_h[:t]).shape == (t + 1, m.num_hidden)


def test_robot_with_the_right_noise_meets_the_same_person(planned, key):
    m, sol = planned
    _, out = simulate(TASK, mutual_robot(TASK, sol, m), bam.human_policy(TASK, 3), people([0.0, 0.5, 1.0], 0.3), key, 3)
    assert not np.asarray(out.impossible).any()
