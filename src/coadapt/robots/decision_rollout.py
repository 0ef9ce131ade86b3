"""Play a robot over decision states: simulated episodes for any task, human-first ones included.

`coadapt.tasks.simulate` asks the robot and the human for their actions at once, which a
human-first task (place-and-drill: the human places, then the robot drills knowing it)
does not fit. Here an episode runs on the task's `coadapt.tasks.Decisions`: it starts at
``decisions.start``; in decision state ``z`` the robot picks ``r``, the human's next action
is drawn, ``h ~ human_probs[z, r]``, the team reward ``reward[z, r, h]`` is added with
discount, and ``z <- successor[z, r, h]``, until a terminal state or ``max_steps`` steps.
A human-first task's opening (``decisions.state = -1``: the robot waits for the first
human action) is not a step of the task: it is not counted, not discounted, and earns 0,
so a return is the task's discounted return of the session.

`replaying_user` is the simulated person of the thesis's robustness study (Sec. 5.7.1):
they replay their demonstrated actions, with probability ``eps`` a random one instead.
`decision_values` evaluates a robot exactly (a linear solve), for checks without Monte
Carlo noise.

Letters: Z decision states, R robot actions, H human actions, X world states, N episodes.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from coadapt.errors import InputError
from coadapt.pytrees import join_static, split_static
from coadapt.tasks.decisions import Decisions


def _by_state(actions, z, key):
    return actions[z]


def decision_robot(actions) -> Partial:
    """A robot that takes ``actions[z]`` in decision state ``z``, as the pytree `rollout_decisions` takes.

    Its array is a leaf, so a new robot of the same size does not recompile the rollout.

    Example:
      >>> import numpy as np
      >>> robot = decision_robot(np.array([3, 0, 1]))
      >>> int(robot(1, None))
      0
    """
    return Partial(_by_state, jnp.asarray(actions, jnp.int32))


def rollout_decisions(decisions: Decisions, robot, human_probs, key, num_episodes: int, max_steps: int, reward=None):
    """Simulate ``num_episodes`` episodes of a robot with a simulated person (vmapped, scanned; jitted).

    Args:
      decisions: the task's `Decisions`.
      robot: int ``[Z]`` a robot action per decision state, or a callable ``(z, key) -> r``
        (best a `jax.tree_util.Partial` over a module-level function, e.g. `decision_robot`:
        then only its arrays are traced and a new one does not recompile).
      human_probs: float ``[Z, R, H]`` the person's next action given ``(z, r)`` (rows of
        live states sum to 1), e.g. from `replaying_user`.
      key: PRNG key.
      num_episodes: ``N``.
      max_steps: the most task steps per episode (the opening not counted).
      reward: float ``[Z, R, H]`` the reward to accumulate (default ``decisions.reward``,
        the task's team reward).

    Returns:
      ``(returns, steps)``: float32 ``[N]`` discounted returns, int32 ``[N]`` task steps taken.

    Example:
      >>> import jax
      >>> import numpy as np
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> always_cw = np.zeros((11, 2, 2)); always_cw[..., 0] = 1.0
      >>> returns, steps = rollout_decisions(d, np.zeros(11, int), always_cw, jax.random.PRNGKey(0), 2, 30)
      >>> steps.tolist(), round(float(returns[0]), 4) == round(10 * 0.95 ** 5, 4)   # 4 -> 10 in 6 steps
      ([6, 6], True)
    """
    num_z, num_r, num_h = np.shape(decisions.successor)
    probs = _check_human_probs(human_probs, decisions, "rollout_decisions")
    if int(num_episodes) < 1 or int(max_steps) < 1:
        raise InputError(f"rollout_decisions: num_episodes and max_steps must be at least 1, got {num_episodes} and {max_steps}")
    if callable(robot):
        act = robot
    else:
        actions = np.asarray(robot)
        if actions.shape != (num_z,) or actions.dtype.kind not in "iu" or (actions < 0).any() or (actions >= num_r).any():
            raise InputError(f"rollout_decisions: robot must be a callable or int actions in [0, {num_r}) of shape "
                             f"[{num_z}], got {actions.dtype} of shape {list(actions.shape)}")
        act = decision_robot(actions)
    table = np.asarray(decisions.reward if reward is None else reward, np.float64)
    if table.shape != (num_z, num_r, num_h) or not np.isfinite(table).all():
        raise InputError(f"rollout_decisions: reward must be finite of shape [{num_z}, {num_r}, {num_h}], got shape {list(table.shape)}")
    opening = np.asarray(decisions.state) < 0
    tables = (jnp.asarray(decisions.successor, jnp.int32), jnp.asarray(table, jnp.float32),
              jnp.asarray(decisions.terminal, bool), jnp.asarray(opening), jnp.asarray(probs, jnp.float32),
              jnp.float32(decisions.discount))
    arrays, static = split_static(act)
    return _rollout(tables, arrays, static, key, int(decisions.start), num_episodes=int(num_episodes),
                    max_steps=int(max_steps), num_scan=int(max_steps) + int(opening.any()))


@partial(jax.jit, static_argnames=("static", "num_episodes", "max_steps", "num_scan"))
def _rollout(tables, arrays, static, key, start, num_episodes: int, max_steps: int, num_scan: int):
    successor, reward, terminal, opening, probs, discount = tables
    act = join_static(arrays, static)
    # every random number in one draw up front, none inside the scan (each PRNG call costs seconds of
    # compilation): per step two words of a raw key for the robot, one word for the human's uniform
    bits = jax.random.bits(key, (num_episodes, num_scan, 3), jnp.uint32)
    keys = bits[..., :2]
    uniforms = (bits[..., 2] >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)  # exact in [0, 1)
    cdf = jnp.cumsum(probs, axis=-1)

    def episode(keys, uniforms):
        def step(carry, noise):
            z, ret, disc, n = carry
            key_r, u = noise
            r = jnp.asarray(act(z, key_r), jnp.int32)
            h = jnp.minimum(jnp.sum(cdf[z, r] <= u * cdf[z, r, -1]), probs.shape[-1] - 1)  # inverse CDF
            live = ~terminal[z] & (n < max_steps)
            counted = live & ~opening[z]
            ret = ret + jnp.where(counted, disc * reward[z, r, h], 0.0)
            disc = jnp.where(counted, disc * discount, disc)
            n = n + counted.astype(jnp.int32)
            z = jnp.where(live, successor[z, r, h], z)
            return (z, ret, disc, n), None

        carry0 = (jnp.asarray(start, jnp.int32), jnp.float32(0.0), jnp.float32(1.0), jnp.int32(0))
        (_, ret, _, n), _ = jax.lax.scan(step, carry0, (keys, uniforms))
        return ret, n

    return jax.vmap(episode)(keys, uniforms)


rollout_decisions.jitted = _rollout


def decision_values(decisions: Decisions, robot_actions, human_probs, reward=None) -> np.ndarray:
    """float64 ``[Z]``: each decision state's expected discounted return under a deterministic robot (exact).

    ``V = r_pi + Gamma P_pi V`` solved as a linear system, with ``V = 0`` at terminal states,
    ``Gamma`` the discount (1 at the opening, as in `rollout_decisions`); ``V[start]`` is
    what `rollout_decisions` estimates as ``max_steps`` grows. A robot that never finishes
    with discount 1 makes the system singular (an `InputError`).

    Args:
      decisions: the task's `Decisions`.
      robot_actions: int ``[Z]``.
      human_probs: float ``[Z, R, H]``.
      reward: float ``[Z, R, H]`` (default ``decisions.reward``).

    Example:
      >>> import numpy as np
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> coin = np.full((11, 2, 2), 0.5)                   # the human pushes either way
      >>> v = decision_values(d, np.zeros(11, int), coin)   # the robot always cw
      >>> bool(v[9] > v[5] > 0), float(v[10])
      (True, 0.0)
    """
    num_z, num_r, num_h = np.shape(decisions.successor)
    pi = np.asarray(robot_actions)
    if pi.shape != (num_z,) or pi.dtype.kind not in "iu" or (pi < 0).any() or (pi >= num_r).any():
        raise InputError(f"decision_values: robot_actions must be int in [0, {num_r}) of shape [{num_z}]")
    probs = _check_human_probs(human_probs, decisions, "decision_values")
    table = np.asarray(decisions.reward if reward is None else reward, np.float64)
    if table.shape != (num_z, num_r, num_h):
        raise InputError(f"decision_values: reward must have shape [{num_z}, {num_r}, {num_h}], got {list(table.shape)}")
    rows = np.arange(num_z)
    p = probs[rows, pi]  # [Z, H]
    live = ~np.asarray(decisions.terminal, bool)
    gamma = np.where(np.asarray(decisions.state) < 0, 1.0, float(decisions.discount)) * live
    r_pi = (p * table[rows, pi]).sum(axis=1) * live
    p_next = np.zeros((num_z, num_z))
    np.add.at(p_next, (np.repeat(rows, num_h), np.asarray(decisions.successor)[rows, pi].reshape(-1)), p.reshape(-1))
    system = np.eye(num_z) - gamma[:, None] * p_next
    try:
        values = np.linalg.solve(system, r_pi)
    except np.linalg.LinAlgError as error:
        raise InputError("decision_values: the robot never finishes from some state and the discount is 1") from error
    return values


def replaying_user(decisions: Decisions, sessions, eps: float, random_actions=None) -> np.ndarray:
    """The thesis's simulated person (Sec. 5.7.1): replays their demonstrated actions, a random one with probability ``eps``.

    "We do this by having a simulated human do a random placing action with a probability
    eps, or the actual action taken by the testing human subject with probability 1 - eps."
    Our reading:

    * *Their action*: the person's human action in each **world state** of their
      demonstrations (``sessions``: the ``state`` and ``human_action`` columns), by majority
      over their sessions (a tie shares the probability evenly). It is replayed wherever
      that world state comes up, whatever the robot did before; the world state where the
      next human action is taken is ``x' = decisions.state[successor[z, r, .]]`` in a
      human-first task (the holes after the step) and ``decisions.state[z]`` in a
      simultaneous one.
    * *A random action*: uniform over the human actions valid there (``decisions.human_valid``);
      with ``random_actions`` (bool ``[H]``, or labels) over those of them that are valid
      (e.g. the three ``place_*`` actions: the thesis's "placing action"), falling back to
      all valid ones where none of those is (all holes full: the person waits).
    * In a world state the person never demonstrated in (reached after a deviation), and
      wherever the demonstrated action is not valid, they act at random.

    Args:
      decisions: the task's `Decisions`.
      sessions: `coadapt.logs.Sessions` of one participant (their demonstrations).
      eps: the probability of a random action, in [0, 1].
      random_actions: optional bool ``[H]`` or a sequence of human action labels.

    Returns:
      float64 ``[Z, R, H]``: ``human_probs`` for `rollout_decisions` and `decision_values`.

    Example:
      >>> import jax
      >>> from coadapt.tasks import decisions, get_task, simulate_demonstrations
      >>> task = get_task("place-and-drill")
      >>> d = decisions(task)
      >>> logs, _ = simulate_demonstrations(task, ["efficient"], jax.random.PRNGKey(0), deviation=0.0, order=[[2, 1, 0]])
      >>> p = replaying_user(d, logs, eps=0.3, random_actions=["place_A", "place_B", "place_C"])
      >>> p[d.start, 3].round(2).tolist()   # first C (0.7 + 0.3 / 3), else a random placing
      [0.1, 0.1, 0.8, 0.0]
    """
    num_z, num_r, num_h = np.shape(decisions.successor)
    eps = float(eps)
    if not 0.0 <= eps <= 1.0:
        raise InputError(f"replaying_user: eps must lie in [0, 1], got {eps}")
    num_x = len(sessions.state_labels)
    expected = num_x * num_h + 1 if decisions.human_first else num_x
    if len(sessions.human_action_labels) != num_h or expected != num_z:
        raise InputError(f"replaying_user: the sessions ({num_x} states, {len(sessions.human_action_labels)} human "
                         f"actions) are not of the decisions' task ({num_z} decision states, {num_h} human actions)")
    mask = np.asarray(sessions.mask, bool)
    people = np.unique(np.asarray(sessions.participant)[mask.any(axis=1)])
    if len(people) != 1:
        raise InputError(f"replaying_user: the sessions must be one participant's, got {len(people)} participants")
    counts = np.zeros((num_x, num_h))
    np.add.at(counts, (np.asarray(sessions.state)[mask], np.asarray(sessions.human_action)[mask]), 1.0)
    top = counts == counts.max(axis=1, keepdims=True)
    shown = np.where(counts.sum(axis=1, keepdims=True) > 0, top / top.sum(axis=1, keepdims=True), 0.0)  # [X, H]

    valid = np.asarray(decisions.human_valid, bool)
    state = np.asarray(decisions.state)
    if decisions.human_first:
        where = state[np.asarray(decisions.successor)[:, :, 0]]  # [Z, R]: the world state after the step
    else:
        where = np.broadcast_to(state[:, None], (num_z, num_r))
    pick = _random_actions_mask(random_actions, sessions.human_action_labels, num_h)
    chosen = valid & pick
    chosen = np.where(chosen.any(axis=-1, keepdims=True), chosen, valid)
    chosen = chosen | ~chosen.any(axis=-1, keepdims=True)
    random = chosen / chosen.sum(axis=-1, keepdims=True)
    replay = np.where((where >= 0)[..., None], shown[np.clip(where, 0, None)], 0.0) * valid
    known = replay.sum(axis=-1, keepdims=True) > 0
    replay = replay / np.where(known, replay.sum(axis=-1, keepdims=True), 1.0)
    return np.where(known, (1.0 - eps) * replay + eps * random, random)


def _random_actions_mask(random_actions, labels, num_h: int) -> np.ndarray:
    if random_actions is None:
        return np.ones(num_h, bool)
    values = list(random_actions)
    if values and all(isinstance(v, str) for v in values):
        unknown = [v for v in values if v not in labels]
        if unknown:
            raise InputError(f"replaying_user: random_actions: unknown human action(s) {unknown} (expected some of: {', '.join(labels)})")
        return np.isin(np.arange(num_h), [labels.index(v) for v in values])
    mask = np.asarray(values)
    if mask.shape != (num_h,) or mask.dtype != bool:
        raise InputError(f"replaying_user: random_actions must be human action labels or bool of shape [{num_h}]")
    return mask


def _check_human_probs(human_probs, decisions: Decisions, where: str) -> np.ndarray:
    shape = np.shape(decisions.successor)
    probs = np.asarray(human_probs, np.float64)
    if probs.shape != shape or not np.isfinite(probs).all() or (probs < 0).any():
        raise InputError(f"{where}: human_probs must be finite, >= 0, of shape {list(shape)}, got shape {list(probs.shape)}")
    live = ~np.asarray(decisions.terminal, bool)
    sums = probs.sum(axis=-1)
    bad = live[:, None] & (np.abs(sums - 1.0) > 1e-5)
    if bad.any():
        z, r = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(f"{where}: human_probs[{z}, {r}] ({decisions.labels[z]}) sums to {sums[z, r]:.6g}, not 1")
    return probs
