"""Rewards per human type in place-and-drill, by inverse RL (thesis Sec. 5.5.3, 5.6).

For a fixed human type the robot faces an MDP (thesis Sec. 5.5.3): its decision states
``z = (holes at the start of the step, the human's action of the step)``
(`coadapt.tasks.decisions`), its actions ``drill_A, drill_B, drill_C, wait``, and the type's
human model ``P(h' | z, r, type)`` for the human's next action, which gives

    transition[z, r, z'] = sum_h' P(h' | z, r, type) [successor[z, r, h'] == z'].

Only valid robot actions may be taken (drilling a hole that is not placed is never
demonstrated: logs refuse it). Terminal decision states (the holes ``DDD``) absorb.

Features of a robot decision ``(z, r)`` (`FEATURES`; all 0 at the opening ``begin``, where the
robot has no choice, and in terminal states), each 0 or 1:

* ``step``: a step of the task is taken (every live decision): a per-step cost or reward.
* ``drill``: ``r`` drills a screw.
* ``unsafe``: ``r`` drills while some hole was still empty at the start of the step (the
  ``safe`` type never does: it waits until every screw is in).
* ``idle``: ``r`` is ``wait`` while a placed screw is undrilled (after the human's action of
  the step; the ``efficient`` type never does).

A reward ``R(z, r) = phi(z, r) . w`` is linear in them. The efficient demonstrations are optimal
for e.g. ``w = (-1, 0, 0, 0)`` (the team's step cost: drill at once), the safe ones for
``w = (-1, 0, -5, 0)`` (never drill while a hole is empty, then drill at once); the weights IRL
learns differ mainly in ``unsafe``. (A "goal reached" feature would be redundant: for episodes
that end, its discounted sum is an affine function of the ``step`` one's.)

`human_probs_from_counts` estimates a type's human model from its demonstrations (counts of
the next human action per world state where it is taken, plus ``smoothing`` over the valid
actions); `coadapt.models.types_policy` gives one from the fitted Markov chains.

Letters: Z decision states, R robot actions, H human actions, F features, S sessions, L steps.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from coadapt.errors import InputError
from coadapt.models.irl import FiniteMDP, Trajectories, check_mdp, match_rate, maxent_irl, projection_irl
from coadapt.tasks.decisions import Decisions, decision_steps, decisions
from coadapt.tasks.drill import EMPTY, HUMAN_ACTIONS, PLACED, ROBOT_ACTIONS, STATE_LABELS, STATUS, WAIT, apply_joint

FEATURES = ("step", "drill", "unsafe", "idle")
"""The names of `drill_features`' columns."""
METHODS = ("maxent", "projection")
"""`fit_type_rewards` methods: `coadapt.models.irl.maxent_irl` or `coadapt.models.irl.projection_irl`."""


class TypeRewards(NamedTuple):
    """The rewards learned per type (`fit_type_rewards`).

    Attributes:
      types: ``[K]`` the type labels, sorted.
      weights: float64 ``[K, F]`` each type's reward weights over `FEATURES`.
      mdps: ``[K]`` each type's `coadapt.models.irl.FiniteMDP`.
      trajectories: ``[K]`` each type's demonstrations as decision steps.
      fits: ``[K]`` each type's `MaxEntResult` or `ProjectionResult`.
      matches: ``[K]`` each type's `MatchReport` on its own demonstrations.
    """

    types: tuple
    weights: np.ndarray
    mdps: tuple
    trajectories: tuple
    fits: tuple
    matches: tuple


def _require_drill(d: Decisions, where: str) -> None:
    expected = tuple(f"{x}|{h}" for x in STATE_LABELS for h in HUMAN_ACTIONS) + ("begin",)
    if not d.human_first or tuple(d.labels) != expected or d.successor.shape[1] != len(ROBOT_ACTIONS):
        raise InputError(f"{where}: the decision states are not place-and-drill's "
                         f"({d.num_states} states; expected {len(expected)})")


def drill_features(d: Decisions) -> np.ndarray:
    """float64 ``[Z, R, F]``: the features of each robot decision (module docstring, `FEATURES`).

    An invalid drill (no screw there) has the effect, and so the features, of ``wait``.

    Example:
      >>> from coadapt.tasks import place_and_drill
      >>> from coadapt.tasks.decisions import decisions
      >>> d = decisions(place_and_drill())
      >>> phi = drill_features(d)
      >>> z = d.labels.index("EEE|place_A")
      >>> phi[z, 0].tolist(), phi[z, 3].tolist()   # drill A now (unsafe: B, C empty) or wait (idle)
      ([1.0, 1.0, 1.0, 0.0], [1.0, 0.0, 0.0, 1.0])
      >>> phi[d.labels.index("PPP|wait"), 1].tolist()   # drill B once every screw is in
      [1.0, 1.0, 0.0, 0.0]
    """
    _require_drill(d, "drill_features")
    num_z, num_r = d.successor.shape[:2]
    phi = np.zeros((num_z, num_r, len(FEATURES)))
    for z in range(num_z):
        if d.terminal[z] or d.state[z] < 0:
            continue
        status, h = STATUS[d.state[z]], int(d.human[z])
        after_human, _, _ = apply_joint(status, WAIT, h)
        for r in range(num_r):
            _, _, robot_ok = apply_joint(status, r, h)
            drills = r != WAIT and robot_ok
            phi[z, r] = (1.0, drills, drills and bool((status == EMPTY).any()),
                         not drills and bool((np.asarray(after_human) == PLACED).any()))
    return phi


def human_probs_from_counts(d: Decisions, z, r, h_next, mask, *, smoothing: float = 1.0) -> np.ndarray:
    """float64 ``[Z, R, H]`` ``P(h' | z, r)`` from counted decision steps, smoothed over valid actions.

    The human's next action is counted per world state where it is taken (in a human-first
    task the state after the step, ``x'(z, r)``; else ``z`` itself):
    ``P(h' | z, r) ∝ (n(x', h') + smoothing) [h' valid]``. Branches into a terminal state have
    one valid action, so probability 1.

    Args:
      d: the `Decisions`.
      z, r, h_next, mask: ``[S, L]`` decision steps (`coadapt.tasks.decisions.decision_steps`).
      smoothing: pseudo-count per valid action (``> 0``, or 0 for plain frequencies; a state
        never seen is then uniform over its valid actions).

    Example:
      >>> from coadapt.tasks import place_and_drill, simulate_demonstrations
      >>> from coadapt.tasks.decisions import decisions, decision_steps
      >>> import jax
      >>> task = place_and_drill()
      >>> d = decisions(task)
      >>> logs, _ = simulate_demonstrations(task, [0], jax.random.PRNGKey(0), 1, deviation=0.0, order=[[0, 1, 2]])
      >>> p = human_probs_from_counts(d, *decision_steps(d, logs))
      >>> [round(x, 2) for x in p[d.labels.index("EEE|place_A"), 0].tolist()]   # at DEE: place_B seen once
      [0.0, 0.5, 0.25, 0.25]
    """
    if smoothing < 0:
        raise InputError(f"human_probs_from_counts: smoothing {smoothing} must be >= 0")
    z, r, h_next, mask = (np.asarray(a) for a in (z, r, h_next, mask))
    if not (z.shape == r.shape == h_next.shape == mask.shape):
        raise InputError(f"human_probs_from_counts: z, r, h_next and mask must share one shape, got "
                         f"{z.shape}, {r.shape}, {h_next.shape}, {mask.shape}")
    num_z, num_r, num_h = d.successor.shape
    mask = mask.astype(bool)
    for name, arr, n in (("z", z, num_z), ("r", r, num_r), ("h_next", h_next, num_h)):
        if ((arr[mask] < 0) | (arr[mask] >= n)).any():
            raise InputError(f"human_probs_from_counts: {name} out of range [0, {n})")
    state = np.asarray(d.state)
    if d.human_first:
        where = state[d.successor[:, :, 0]]  # [Z, R] the world state the next human action is taken on
    else:
        where = np.broadcast_to(np.arange(num_z)[:, None], (num_z, num_r))
    counts = np.zeros((int(state.max()) + 1 if d.human_first else num_z, num_h))
    np.add.at(counts, (where[z[mask], r[mask]], h_next[mask]), 1.0)
    valid = np.asarray(d.human_valid, bool)
    raw = (counts[where] + smoothing) * valid  # [Z, R, H]
    uniform = valid / np.maximum(valid.sum(axis=2, keepdims=True), 1)
    total = raw.sum(axis=2, keepdims=True)
    return np.where(total > 0, raw / np.where(total > 0, total, 1.0), uniform)


def type_mdp(d: Decisions, human_probs, features=None) -> FiniteMDP:
    """The robot's MDP against one human type (module docstring), checked, as JAX arrays.

    Args:
      d: place-and-drill's `Decisions`.
      human_probs: ``[Z, R, H]`` the type's ``P(h' | z, r)``: rows of live decisions sum to 1,
        no mass on invalid next actions.
      features: ``[Z, R, F]`` (default `drill_features`).

    Example:
      >>> from coadapt.tasks import place_and_drill
      >>> from coadapt.tasks.decisions import decisions
      >>> d = decisions(place_and_drill())
      >>> uniform = d.human_valid / d.human_valid.sum(axis=2, keepdims=True)
      >>> m = type_mdp(d, uniform)
      >>> m.transition.shape, m.features.shape, float(m.initial[d.start])
      ((109, 4, 109), (109, 4, 4), 1.0)
    """
    phi = drill_features(d) if features is None else np.asarray(features, np.float64)
    num_z, num_r, num_h = d.successor.shape
    probs = np.asarray(human_probs, np.float64)
    if probs.shape != (num_z, num_r, num_h):
        raise InputError(f"type_mdp: human_probs must be [Z, R, H] = {(num_z, num_r, num_h)}, got {probs.shape}")
    if phi.ndim != 3 or phi.shape[:2] != (num_z, num_r):
        raise InputError(f"type_mdp: features must be [Z, R, F] with Z, R = {(num_z, num_r)}, got {phi.shape}")
    live = np.asarray(d.robot_valid, bool) & ~np.asarray(d.terminal, bool)[:, None]
    bad = np.argwhere(live[:, :, None] & ~np.asarray(d.human_valid, bool) & (probs != 0))
    if bad.size:
        zi, ri, hi = bad[0]
        raise InputError(f"type_mdp: human_probs[{zi}, {ri}, {hi}] ({d.labels[zi]}, robot {ROBOT_ACTIONS[ri]}) puts "
                         f"mass on {HUMAN_ACTIONS[hi]}, which is not valid there")
    bad = np.argwhere(live & ((np.abs(probs.sum(axis=2) - 1.0) > 1e-6) | (probs < 0).any(axis=2)))
    if bad.size:
        zi, ri = bad[0]
        raise InputError(f"type_mdp: human_probs[{zi}, {ri}] ({d.labels[zi]}, robot {ROBOT_ACTIONS[ri]}) is not a "
                         f"distribution (sums to {probs[zi, ri].sum():.6g})")
    transition = np.zeros((num_z, num_r, num_z))
    zz, rr, hh = np.meshgrid(np.arange(num_z), np.arange(num_r), np.arange(num_h), indexing="ij")
    np.add.at(transition, (zz, rr, d.successor[zz, rr, hh]), np.where(live[:, :, None], probs, 0.0))
    terminal = np.asarray(d.terminal, bool)
    transition[terminal] = np.eye(num_z)[terminal][:, None, :]
    transition[~live & ~terminal[:, None]] = np.eye(num_z)[np.nonzero(~live & ~terminal[:, None])[0]]
    initial = np.zeros(num_z)
    initial[d.start] = 1.0
    return check_mdp(FiniteMDP(transition, phi, np.float64(d.discount), initial, terminal,
                               np.asarray(d.robot_valid, bool)))


def type_trajectories(d: Decisions, sessions) -> Trajectories:
    """The sessions as decision steps ``(z, r)`` (`coadapt.tasks.decisions.decision_steps`).

    Example:
      >>> from coadapt.tasks import place_and_drill, simulate_demonstrations
      >>> from coadapt.tasks.decisions import decisions
      >>> import jax
      >>> task = place_and_drill()
      >>> d = decisions(task)
      >>> logs, _ = simulate_demonstrations(task, [0], jax.random.PRNGKey(0), 1, deviation=0.0, order=[[0, 1, 2]])
      >>> traj = type_trajectories(d, logs)
      >>> [d.labels[z] for z in traj.state[0]], traj.action[0].tolist()
      (['begin', 'EEE|place_A', 'DEE|place_B', 'DDE|place_C'], [3, 0, 1, 2])
    """
    z, r, _, mask = decision_steps(d, sessions)
    return Trajectories(np.asarray(z, np.int32), np.asarray(r, np.int32), np.asarray(mask, bool))


def fit_type_rewards(task, sessions, participant_types, key, *, method: str = "maxent", human_probs=None,
                     smoothing: float = 1.0, **options) -> TypeRewards:
    """Learn a reward per human type from that type's demonstrations (thesis Sec. 5.5.3).

    For each type: its sessions as decision steps, its MDP (`type_mdp`) with the human model
    ``human_probs[k]`` or, by default, `human_probs_from_counts` of its own steps, then
    `coadapt.models.irl.maxent_irl` or `coadapt.models.irl.projection_irl`.

    Args:
      task: the place-and-drill `coadapt.tasks.Task`.
      sessions: `coadapt.logs.Sessions` of that task.
      participant_types: int ``[P]`` the type of each participant (e.g. from clustering).
      key: PRNG key (the projection method's random first policy; split per type).
      method: ``"maxent"`` or ``"projection"`` (`METHODS`).
      human_probs: optional ``{type: [Z, R, H]}`` human models.
      smoothing: the counts' pseudo-count when ``human_probs`` is not given.
      **options: passed to the IRL function (e.g. ``l2``, ``eps``).

    Returns:
      `TypeRewards`.

    Example:
      >>> import jax
      >>> from coadapt.tasks import place_and_drill, simulate_demonstrations
      >>> task = place_and_drill()
      >>> logs, truth = simulate_demonstrations(task, [0, 1], jax.random.PRNGKey(1), 3, deviation=0.0)
      >>> out = fit_type_rewards(task, logs, truth.type, jax.random.PRNGKey(2), method="projection", output="nearest")
      >>> [round(m.rate, 2) for m in out.matches]   # the demonstrated actions are optimal for the learned rewards
      [1.0, 1.0]
      >>> unsafe = FEATURES.index("unsafe")   # the safe type's reward penalises unsafe drills more
      >>> bool(out.weights[1, unsafe] / abs(out.weights[1]).sum() < out.weights[0, unsafe] / abs(out.weights[0]).sum())
      True
    """
    if method not in METHODS:
        raise InputError(f"fit_type_rewards: method {method!r} (expected one of: {', '.join(METHODS)})")
    types = np.asarray(participant_types).reshape(-1)
    participant = np.asarray(sessions.participant)
    if types.shape[0] != sessions.num_participants:
        raise InputError(f"fit_type_rewards: {types.shape[0]} participant types for {sessions.num_participants} "
                         "participants")
    d = decisions(task)
    _require_drill(d, "fit_type_rewards")
    z, r, h_next, mask = decision_steps(d, sessions)
    labels = tuple(sorted(set(types.tolist())))
    keys = jax.random.split(key, len(labels))
    phi = drill_features(d)
    out_w, mdps, trajs, fits, matches = [], [], [], [], []
    for k, label in enumerate(labels):
        rows = types[participant] == label
        if human_probs is not None and label not in human_probs:
            raise InputError(f"fit_type_rewards: human_probs has no model for type {label!r}")
        probs = (human_probs[label] if human_probs is not None
                 else human_probs_from_counts(d, z[rows], r[rows], h_next[rows], mask[rows], smoothing=smoothing))
        mdp = type_mdp(d, probs, phi)
        traj = Trajectories(z[rows], r[rows], mask[rows])
        if method == "maxent":
            fit = maxent_irl(mdp, traj, **options)
        else:
            fit = projection_irl(mdp, traj, keys[k], **options)
        w = np.asarray(fit.weights, np.float64)
        out_w.append(w)
        mdps.append(mdp)
        trajs.append(traj)
        fits.append(fit)
        matches.append(match_rate(mdp, w, traj))
    return TypeRewards(labels, np.stack(out_w), tuple(mdps), tuple(trajs), tuple(fits), tuple(matches))


__all__ = ["FEATURES", "METHODS", "TypeRewards", "drill_features", "fit_type_rewards", "human_probs_from_counts",
           "type_mdp", "type_trajectories"]
