"""Play a robot against simulated people, many participants at once.

`HumanPolicy` and `RobotPolicy` are NamedTuples of pure functions (like optax's
``GradientTransformation``): any human model and any robot plug in. The simulator
vmaps over participants and scans over sessions and steps.

Policies are pytrees. The built-in ones wrap module-level functions in
`jax.tree_util.Partial`, so their arrays are leaves (traced) and the functions sit in
the tree structure: `rollout` compiles once per structure and shapes, however often the
policies are rebuilt. Leaves that are not arrays (a user's lambdas or closures, Python
numbers) are static: such a policy compiles again whenever those objects are new.

Letters: P participants, S sessions per participant, T steps, H human actions.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import ImpossibleObservation
from coadapt.logs.sessions import Sessions, sessions_from_arrays
from coadapt.pytrees import join_static, split_static


class HumanPolicy(NamedTuple):
    """A simulated person.

    Attributes:
      init: ``params -> state`` at the start of each session.
      probs: ``(params, state, x) -> [H]`` action probabilities in world state x.
      update: ``(params, state, x, robot_action, human_action) -> state``.
    """

    init: Callable[[Any], Any]
    probs: Callable[[Any, Any, jax.Array], jax.Array]
    update: Callable[..., Any]


class RobotPolicy(NamedTuple):
    """A robot.

    Attributes:
      init: ``key -> state`` once per participant (it persists across sessions).
      start: ``state -> state`` at the start of each session.
      act: ``(state, x, key) -> robot action``.
      update: ``(state, x, robot_action, human_action) -> state`` after each step.
      impossible: optional ``state -> bool``: True once the robot's model of the person
        gave an observed action probability zero under every hidden value (``None``: a
        robot without such a model). `simulate` raises `ImpossibleObservation` then.
    """

    init: Callable[[jax.Array], Any]
    start: Callable[[Any], Any]
    act: Callable[[Any, jax.Array, jax.Array], jax.Array]
    update: Callable[..., Any]
    impossible: Optional[Callable[[Any], jax.Array]] = None


class Rollout(NamedTuple):
    """Simulated steps, per participant.

    Attributes:
      state, robot_action, human_action: int32 ``[P, S, T]``.
      mask: bool ``[P, S, T]`` True on steps that happened.
      final_state: int32 ``[P, S]`` world state when the session ended.
      discounted_return: float ``[P, S]`` discounted sum of rewards of each session.
      impossible: bool ``[P, S, T]`` True on steps after which the robot's belief was
        impossible (`RobotPolicy.impossible`; all False for robots without one).
    """

    state: jax.Array
    robot_action: jax.Array
    human_action: jax.Array
    mask: jax.Array
    final_state: jax.Array
    discounted_return: jax.Array
    impossible: jax.Array


def _keep_live(live, new, old):
    return jax.tree_util.tree_map(lambda n, o: jnp.where(live, n, o), new, old)


@partial(jax.jit, static_argnames=("static", "num_sessions", "max_steps"))
def _rollout(task_arrays, policy_arrays, static, human_params, key, num_sessions: int, max_steps: int) -> Rollout:
    next_state, reward, terminal, start_state, discount = task_arrays
    robot, human = join_static(policy_arrays, static)
    impossible = robot.impossible if robot.impossible is not None else (lambda state: jnp.zeros((), bool))
    num_participants = jax.tree_util.tree_leaves(human_params)[0].shape[0]

    def participant(params, key):
        key_init, key_sessions = jax.random.split(key)

        def session(robot_state, key):
            def step(carry, key):
                x, done, h_state, r_state, ret, disc = carry
                key_r, key_h = jax.random.split(key)
                a_r = robot.act(r_state, x, key_r)
                a_h = jax.random.categorical(key_h, jnp.log(human.probs(params, h_state, x)))
                live = ~done
                x_next = jnp.where(live, next_state[x, a_r, a_h], x)
                ret = ret + jnp.where(live, disc * reward[x, a_r, a_h], 0.0)
                h_state = _keep_live(live, human.update(params, h_state, x, a_r, a_h), h_state)
                r_new = robot.update(r_state, x, a_r, a_h)
                bad = live & impossible(r_new)
                carry = (x_next, done | terminal[x_next], h_state, _keep_live(live, r_new, r_state), ret, disc * discount)
                return carry, (x, a_r, a_h, live, bad)

            x0 = jnp.asarray(start_state, jnp.int32)
            carry0 = (x0, terminal[x0], human.init(params), robot.start(robot_state), 0.0, 1.0)
            (x_end, _, _, robot_state, ret, _), steps = jax.lax.scan(step, carry0, jax.random.split(key, max_steps))
            return robot_state, (*steps, x_end, ret)

        _, out = jax.lax.scan(session, robot.init(key_init), jax.random.split(key_sessions, num_sessions))
        return out

    x, a_r, a_h, live, bad, x_end, ret = jax.vmap(participant)(human_params, jax.random.split(key, num_participants))
    return Rollout(x, a_r, a_h, live, x_end, ret, bad)


def rollout(task_arrays, robot: RobotPolicy, human: HumanPolicy, human_params, key, num_sessions: int, max_steps: int) -> Rollout:
    """Simulate ``num_sessions`` sessions for each participant in ``human_params`` (jitted).

    Args:
      task_arrays: ``(next_state [X,R,H], reward [X,R,H], terminal [X], start_state, discount)``.
      robot, human: the policies (pytrees; see the module docstring for what recompiles).
      human_params: a pytree whose leaves have a leading ``[P]`` axis.
      key: PRNG key.
      num_sessions, max_steps: static sizes.

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.tasks.robots import fixed_robot
      >>> from coadapt.models import bam
      >>> task = table_carrying()
      >>> people = bam.Params.create(alpha=[1.0], eps=0.0, preferred_mode=task.preferred_mode)
      >>> out = rollout(task_arrays(task), fixed_robot(task), bam.human_policy(task), people, jax.random.PRNGKey(0), 1, 20)
      >>> out.final_state.tolist()
      [[10]]
    """
    arrays, static = split_static((robot, human))
    return _rollout(task_arrays, arrays, static, human_params, key, num_sessions=int(num_sessions), max_steps=int(max_steps))


rollout.jitted = _rollout


def task_arrays(task):
    """The arrays of a `Task` that `rollout` needs."""
    return (
        jnp.asarray(task.next_state),
        jnp.asarray(task.reward, jnp.float32),
        jnp.asarray(task.terminal),
        int(task.start_state),
        float(task.discount),
    )


def simulate(task, robot: RobotPolicy, human: HumanPolicy, human_params, key, num_sessions: int = 1, max_steps: int | None = None):
    """Simulate a study and return it as `Sessions` (the form the log readers give).

    Args:
      task: a `Task`.
      robot, human: the policies.
      human_params: pytree with a leading ``[P]`` axis (e.g. `coadapt.models.bam.Params`).
      key: PRNG key.
      num_sessions: sessions per participant.
      max_steps: step limit per session (default: the task's).

    Returns:
      ``(sessions, rollout)``: the logs and the raw `Rollout` (final states, returns).

    Raises:
      ImpossibleObservation: a simulated person took an action that the robot's model gives
        probability zero under every hidden value (e.g. a robot planned with ``eps = 0``);
        the message names the first such participant, session and step.

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.tasks.robots import fixed_robot
      >>> from coadapt.models import bam
      >>> task = table_carrying()
      >>> params = bam.Params.create(alpha=[0.0, 1.0], eps=0.0, preferred_mode=task.preferred_mode)
      >>> logs, out = simulate(task, fixed_robot(task), bam.human_policy(task, k=3), params, jax.random.PRNGKey(0))
      >>> out.final_state.tolist()   # the adaptive one reaches Goal 1; the other never moves
      [[4], [10]]
    """
    max_steps = task.max_steps if max_steps is None else int(max_steps)
    out = rollout(task_arrays(task), robot, human, human_params, key, int(num_sessions), max_steps)
    num_p, num_s, num_t = out.state.shape
    flat = lambda a: np.asarray(a).reshape(num_p * num_s, num_t)
    lengths = flat(out.mask).sum(axis=1)
    width = int(max(1, lengths.max()))
    participant = np.repeat(np.arange(num_p), num_s)
    sessions = sessions_from_arrays(
        flat(out.state)[:, :width],
        flat(out.robot_action)[:, :width],
        flat(out.human_action)[:, :width],
        flat(out.mask)[:, :width],
        participant,
        task,
        round=np.tile(np.arange(num_s), num_p),
    )
    _check_possible(out, sessions)
    return sessions, out


def _check_possible(out: Rollout, sessions: Sessions) -> None:
    """Raise `ImpossibleObservation` at the first step that made the robot's belief impossible."""
    bad = np.argwhere(np.asarray(out.impossible))
    if not len(bad):
        return
    p, s, t = (int(v) for v in bad[0])
    num_s = out.state.shape[1]
    x, a_r, a_h = (int(np.asarray(v)[p, s, t]) for v in (out.state, out.robot_action, out.human_action))
    others = len(np.unique(bad[:, 0])) - 1
    raise ImpossibleObservation(
        f"participant {p} ({sessions.participant_ids[p]}), session {s} ({sessions.session_ids[p * num_s + s]}), step {t}: "
        f"the human's action {sessions.human_action_labels[a_h]!r} (robot {sessions.robot_action_labels[a_r]!r}, "
        f"state {sessions.state_labels[x]!r}) has probability zero under every hidden value of the robot's model "
        f"(planned with eps = 0?)" + (f"; {others} more participant(s) likewise" if others else "")
    )
