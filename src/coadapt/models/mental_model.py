"""The cross-training mental model (Nikolaidis & Shah, HRI 2013, Secs. II-III): an MDP the robot learns.

The robot's teaming model is an MDP over the task's decision states
(`coadapt.tasks.decisions`): in decision state ``z`` the robot takes ``a``, then the
human's next action ``h`` (the branch) moves the team to ``z' = successor[z, a, h]``.

* **Transitions** (paper Sec. III-B, the forward phase): ``T(z, a, z')``, the probability
  that after robot action ``a`` in ``z`` the human acts so that the next state is ``z'``,
  is the normalised sum of a *pre-observation count* and the observed counts::

      T(z, a, .) ∝ c * T0(z, a, .) + n(z, a, .)

  ``T0`` is the prior model (default: uniform over the human actions valid where they are
  taken), ``c`` the pre-observation count (the size of an imaginary sample drawn from
  ``T0``: the designer's confidence in it), ``n`` the branches counted in forward-phase
  sessions. The model stores them per human action, ``[Z, R, H]``; since the successor is
  a function of ``(z, a, h)`` this is the same model as ``[Z, R, Z]`` (`transition` sums the
  branches into next states). A ``(z, a)`` with no count and no prior mass falls back to
  uniform over its valid branches.
* **Rewards** (Sec. III-B, Eq. 2, the rotation phase): the human performs the robot's role;
  for every state and action shown, ``R(z, a) <- R(z, a) + r``. A rotation-phase session's
  ``robot_action`` column is what the human did in the robot's role. The opening of a
  human-first task (``"begin"``, where the robot has one valid action) is not a
  demonstration and is not counted. Nor is a *standstill* (`standstills`): a robot action
  after which the team is back in the same decision state whatever the human can do next
  (in place-and-drill, the robot waiting when no hole is empty, so the human can only wait
  too). A demonstration that paused there left the state by another action later (a
  rotation phase runs until the task's final state); Eq. 2 would put ``r`` on a self-loop
  instead, and with ``r`` larger than the step's cost, as Sec. III-B asks, the MDP's optimum
  is to stay in that state for ever (worth ``(R0 + r) / (1 - gamma)``): a robot that never
  finishes, which no demonstration showed. A stationary policy cannot "wait once" in a state
  that repeats, so the pause is no preference the model can hold; the action that left the
  state is.
* **Policy**: optimal for that MDP by value iteration (`solve`), with the task's discount.

`from_demonstrations` builds both parts from the same joint demonstrations, which is what
the thesis's robustness comparison does (Sec. 5.7.1: "We use the demonstrated sequences of
the testing subject as input to the cross-training algorithm"). `entropy_rate` (Eq. 1) and
`similarity` (Sec. II-C) measure the model against the person.

Letters: Z decision states, R robot actions, H human actions, S sessions, L decision steps.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError
from coadapt.tasks.decisions import Decisions, decision_steps

TIE_TOLERANCE = 1e-4  # relative: robot actions whose Q is this close to the best are tied


class MentalModel(NamedTuple):
    """The robot's MDP of the team (module docstring).

    Attributes:
      counts: float ``[Z, R, H]`` observed branches ``n(z, a, h)``: how often, after robot
        action ``a`` in ``z``, the human's next action was ``h`` (forward phase).
      prior_counts: float ``[Z, R, H]`` the pre-observation count times the prior model,
        ``c * T0(z, a, h)``.
      reward: float ``[Z, R]`` ``R(z, a)``.
      demonstrated: int ``[Z, R]`` how many rotation-phase demonstrations of ``(z, a)`` went
        into ``reward`` (it breaks ties in `solve`).
      successor: int ``[Z, R, H]`` the decision state each branch leads to (from `Decisions`).
      human_valid: bool ``[Z, R, H]`` the valid branches (from `Decisions`).
    """

    counts: np.ndarray
    prior_counts: np.ndarray
    reward: np.ndarray
    demonstrated: np.ndarray
    successor: np.ndarray
    human_valid: np.ndarray


# ------------------------------------------------------------------ construction and updates


def initial_model(decisions: Decisions, prior_probs=None, pre_observation_count: float = 1.0,
                  initial_reward=None) -> MentalModel:
    """The model before training: prior transitions weighted by the pre-observation count, and initial rewards.

    ``prior_counts = c * T0`` and ``counts = 0``, so ``T = T0`` until sessions are counted.

    Args:
      decisions: the task's `coadapt.tasks.Decisions`.
      prior_probs: float ``[Z, R, H]`` the prior model ``T0(z, a, h)`` over the human's next
        action; each row with a valid branch sums to 1 and puts no mass on invalid
        branches. Default: uniform over the valid branches.
      pre_observation_count: ``c >= 0``, the size of the imaginary prior sample per ``(z, a)``.
      initial_reward: float ``[Z, R]`` ``R(z, a)`` from prior knowledge; ``"task"``: the task's
        team reward expected under the prior model, ``sum_h T0(z, a, h) reward[z, a, h]``;
        default 0 (then only the demonstrations reward anything: with rewarded actions on
        a cycle, as in table carrying, the optimal policy may prefer to go round the cycle
        rather than finish, since finishing ends the rewards).

    Returns:
      A `MentalModel`.

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> m = initial_model(d, pre_observation_count=2.0)
      >>> m.prior_counts[4, 0].tolist(), float(m.reward.sum())
      ([1.0, 1.0], 0.0)
    """
    num_z, num_r, num_h = np.shape(decisions.successor)
    valid = np.asarray(decisions.human_valid, bool)
    c = _nonnegative(pre_observation_count, "initial_model: pre_observation_count")
    if prior_probs is None:
        prior = _uniform_over(valid)
    else:
        prior = _check_prior(np.asarray(prior_probs, np.float64), decisions)
    if initial_reward is None:
        reward = np.zeros((num_z, num_r))
    elif isinstance(initial_reward, str) and initial_reward == "task":
        reward = (prior * np.asarray(decisions.reward, np.float64)).sum(axis=-1)
    elif isinstance(initial_reward, str):
        raise InputError(f"initial_model: initial_reward {initial_reward!r}: expected 'task', None or an array [Z, R]")
    else:
        reward = np.array(initial_reward, np.float64)
        if reward.shape != (num_z, num_r) or not np.isfinite(reward).all():
            raise InputError(f"initial_model: initial_reward must be finite of shape [{num_z}, {num_r}], got shape {reward.shape}")
    return MentalModel(
        counts=np.zeros((num_z, num_r, num_h)), prior_counts=c * prior, reward=reward,
        demonstrated=np.zeros((num_z, num_r), np.int64), successor=np.asarray(decisions.successor, np.int32).copy(),
        human_valid=valid.copy())


def forward_update(model: MentalModel, decisions: Decisions, sessions) -> MentalModel:
    """Count the branches ``(z, a, h')`` observed in forward-phase sessions (paper Fig. 1, line 5).

    ``counts[z, a, h'] += 1`` for each decision step of each session (`coadapt.tasks.decision_steps`:
    the decision state, the robot's action, the human's next action; the last step of a
    session cut short before the goal has no next action and is not counted).

    Args:
      model: the current `MentalModel`.
      decisions: the task's `Decisions`.
      sessions: `coadapt.logs.Sessions` of the task (forward phase: each agent in its own role).

    Returns:
      The updated `MentalModel` (a new one; ``model`` is unchanged).

    Raises:
      InputError: the sessions are of another task, or a logged branch is invalid (naming
        the session and step).

    Example:
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.tasks import decisions, get_task
      >>> task = get_task("table-carrying")
      >>> d = decisions(task)
      >>> logs = sessions_from_arrays([[4, 5]], [[0, 0]], [[0, 1]], [[True, True]], [0], task)  # cw,cw then cw,ccw
      >>> m = forward_update(initial_model(d), d, logs)
      >>> m.counts[4, 0].tolist(), m.counts[5, 0].tolist()
      ([1.0, 0.0], [0.0, 1.0])
    """
    _check_model(model, decisions, "forward_update")
    z, r, h, mask = _decision_steps(decisions, sessions, "forward_update")
    bad = mask & ~np.asarray(decisions.human_valid, bool)[z, r, h]
    if bad.any():
        s, l = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(f"forward_update: session {sessions.session_ids[s]!r}, decision step {l} "
                         f"({decisions.labels[z[s, l]]}, robot {sessions.robot_action_labels[r[s, l]]!r}): the human's "
                         f"next action {sessions.human_action_labels[h[s, l]]!r} is invalid there")
    counts = model.counts.copy()
    np.add.at(counts, (z[mask], r[mask], h[mask]), 1.0)
    return model._replace(counts=counts)


def rotation_update(model: MentalModel, decisions: Decisions, sessions, r: float = 1.0) -> MentalModel:
    """Add ``r`` to ``R(z, a)`` for each state and robot action the human showed (paper Eq. 2; Fig. 1, line 7).

    In a rotation-phase session the human does the robot's role: its ``robot_action``
    column is the human's demonstration. Every logged step counts (the last one too, and
    repeated demonstrations add up), except the opening of a human-first task and the
    standstills (`standstills`: an action that leaves the team in the same decision state
    whatever the human does next). Rewarding a standstill would make a self-loop worth
    ``(R0 + r) / (1 - gamma)``, more than finishing the task once ``r`` exceeds the step's
    cost, so the robot would never finish (module docstring); the demonstration itself
    left that state by another action, which is counted.

    Args:
      model: the current `MentalModel`.
      decisions: the task's `Decisions`.
      sessions: `coadapt.logs.Sessions` of the rotation phase.
      r: the reward increment (large against the initial rewards, for the demonstrations
        to shape the policy).

    Returns:
      The updated `MentalModel`.

    Raises:
      InputError: the sessions are of another task, ``r`` is not finite, or a demonstrated
        robot action is invalid where it was taken (naming the session and step).

    Example:
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.tasks import decisions, get_task
      >>> task = get_task("table-carrying")
      >>> d = decisions(task)
      >>> logs = sessions_from_arrays([[4, 4]], [[1, 1]], [[0, 0]], [[True, True]], [0], task)  # ccw twice in 4
      >>> m = rotation_update(initial_model(d), d, logs, r=5.0)
      >>> m.reward[4].tolist(), m.demonstrated[4].tolist()
      ([0.0, 10.0], [0, 2])

      A pause with every hole full (both wait at PPD, then the robot drills A) rewards the drill only:

      >>> task = get_task("place-and-drill")
      >>> d = decisions(task)
      >>> x = [task.state_labels.index(v) for v in ("PPD", "PPD", "DPD")]
      >>> logs = sessions_from_arrays([x], [[3, 0, 1]], [[3, 3, 3]], [[True] * 3], [0], task)  # wait, drill A, drill B
      >>> m = rotation_update(initial_model(d), d, logs, r=5.0)
      >>> m.reward[d.labels.index("PPD|wait")].tolist()   # drill A, drill B, drill C, wait
      [5.0, 0.0, 0.0, 0.0]
    """
    _check_model(model, decisions, "rotation_update")
    if not np.isfinite(float(r)):
        raise InputError(f"rotation_update: r must be finite, got {r}")
    z, a, mask = _robot_steps(decisions, sessions, "rotation_update")
    bad = mask & ~np.asarray(decisions.robot_valid, bool)[z, a]
    if bad.any():
        s, t = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(f"rotation_update: session {sessions.session_ids[s]!r}, step {t} ({decisions.labels[z[s, t]]}): "
                         f"the demonstrated robot action {sessions.robot_action_labels[a[s, t]]!r} is invalid there")
    mask = mask & ~standstills(decisions)[z, a]
    shown = np.zeros_like(model.demonstrated)
    np.add.at(shown, (z[mask], a[mask]), 1)
    return model._replace(reward=model.reward + float(r) * shown, demonstrated=model.demonstrated + shown)


def from_demonstrations(decisions: Decisions, sessions, prior_probs=None, pre_observation_count: float = 1.0,
                        r: float = 1.0, initial_reward=None) -> MentalModel:
    """The model learned from joint demonstrations: transitions and rewards from the same sessions.

    ``rotation_update(forward_update(initial_model(...), sessions), sessions, r)``: the
    demonstrations' human actions give ``T``, their robot actions (shown by the human) give
    ``R`` (thesis Sec. 5.7.1).

    Args:
      decisions: the task's `Decisions`.
      sessions: the demonstrations, `coadapt.logs.Sessions`.
      prior_probs, pre_observation_count, initial_reward: as in `initial_model`.
      r: as in `rotation_update`.

    Returns:
      A `MentalModel`.

    Example:
      >>> import jax
      >>> from coadapt.tasks import decisions, get_task, simulate_demonstrations
      >>> task = get_task("place-and-drill")
      >>> d = decisions(task)
      >>> logs, _ = simulate_demonstrations(task, ["efficient"], jax.random.PRNGKey(0), deviation=0.0, order=[[0, 1, 2]])
      >>> m = from_demonstrations(d, logs)
      >>> z = d.labels.index("EEE|place_A")
      >>> m.demonstrated[z].tolist(), m.counts[z, 0].tolist()   # drill A (3 times); next the human placed B
      ([3, 0, 0, 0], [0.0, 3.0, 0.0, 0.0])
    """
    model = initial_model(decisions, prior_probs, pre_observation_count, initial_reward)
    return rotation_update(forward_update(model, decisions, sessions), decisions, sessions, r)


def standstills(decisions: Decisions) -> np.ndarray:
    """bool ``[Z, R]``: the robot actions after which the team is back where it was, whatever the human does next.

    ``(z, a)`` is a standstill when ``z`` is live and every valid next human action leads to
    ``successor[z, a, h] = z``: a certain self-loop of the decision MDP, whatever ``T``
    says. `rotation_update` does not reward one (module docstring). In place-and-drill these
    are the robot's ``wait`` when no hole is empty (the human can only wait too); table
    carrying has none (a push of the human can always move the table).

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("place-and-drill"))
      >>> stay = standstills(d)
      >>> sorted({d.labels[z] for z, a in zip(*np.nonzero(stay & d.robot_valid))})[:3], int(stay.sum(0)[3])
      (['DDP|wait', 'DPD|wait', 'DPP|wait'], 7)
      >>> bool(standstills(decisions(get_task("table-carrying"))).any())
      False
    """
    successor = np.asarray(decisions.successor)
    valid = np.asarray(decisions.human_valid, bool)
    back = (successor == np.arange(successor.shape[0])[:, None, None]) | ~valid
    live = ~np.asarray(decisions.terminal, bool)
    return live[:, None] & valid.any(axis=-1) & back.all(axis=-1)


# ------------------------------------------------------------------ the estimated MDP


def next_action_probs(model: MentalModel) -> np.ndarray:
    """float64 ``[Z, R, H]``: the estimated probability of each human next action, ``(c T0 + n) / sum``.

    A row with no count and no prior mass is uniform over its valid branches (over all
    ``H`` if none is valid).

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> m = initial_model(d, pre_observation_count=2.0)
      >>> m = m._replace(counts=m.counts + (np.arange(2) == 0) * 2.0)   # cw seen twice everywhere
      >>> next_action_probs(m)[4, 0].tolist()
      [0.75, 0.25]
    """
    total = np.asarray(model.counts, np.float64) + np.asarray(model.prior_counts, np.float64)
    mass = total.sum(axis=-1, keepdims=True)
    fallback = _uniform_over(np.asarray(model.human_valid, bool))
    return np.where(mass > 0, total / np.where(mass > 0, mass, 1.0), fallback)


def transition(model: MentalModel) -> np.ndarray:
    """float64 ``[Z, R, Z]``: ``T(z, a, z')``, the branches' probabilities summed into their next states.

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> t = transition(initial_model(d))
      >>> float(t[4, 0, 5]), float(t[4, 0, 4]), float(t.sum(axis=-1).min())   # cw: moves if the human pushes cw too
      (0.5, 0.5, 1.0)
    """
    probs = next_action_probs(model)
    num_z, num_r, _ = probs.shape
    out = np.zeros((num_z, num_r, num_z))
    zi, ri = np.meshgrid(np.arange(num_z), np.arange(num_r), indexing="ij")
    np.add.at(out, (zi[..., None], ri[..., None], np.asarray(model.successor)), probs)
    return out


def solve(model: MentalModel, decisions: Decisions, discount: float | None = None, tol: float = 1e-5,
          max_iterations: int = 10_000):
    """The robot's optimal policy for its model: value iteration (jitted) on the estimated MDP.

    ``Q(z, a) = R(z, a) + gamma_z * sum_h T(z, a, h) V(successor[z, a, h])``,
    ``V(z) = max over valid a of Q(z, a)``, ``V = 0`` at terminal states, iterated from
    ``V = 0`` until the largest change is below ``tol`` (or ``max_iterations``).
    ``gamma_z`` is the discount, except at a human-first task's opening (no world state:
    ``decisions.state = -1``), which is not a step of the task and is not discounted.

    Invalid robot actions get ``Q = -inf`` and are never chosen; at terminal states the
    valid actions have ``Q = 0``. Ties (Q within ``1e-4 * max(1, |max Q|)`` of the best)
    go deterministically to the tied action demonstrated most often in the rotation
    phase (``model.demonstrated``), then to the lowest action index.

    Args:
      model: a `MentalModel`.
      decisions: the task's `Decisions` (robot validity, terminal states, discount).
      discount: overrides ``decisions.discount`` (the paper used 0.9).
      tol: stopping tolerance on the value change of one sweep.
      max_iterations: the most sweeps.

    Returns:
      ``(q, policy)``: float32 ``[Z, R]`` and int32 ``[Z]``.

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> from coadapt.logs import sessions_from_arrays
      >>> task = get_task("table-carrying")
      >>> d = decisions(task)
      >>> shown = sessions_from_arrays([[4, 5, 6, 7, 8, 9]], [[0] * 6], [[0] * 6], [[True] * 6], [0], task)  # cw to Goal 1
      >>> q, policy = solve(from_demonstrations(d, shown, initial_reward="task"), d)
      >>> [task.robot_actions[a] for a in policy[1:10]]
      ['cw', 'cw', 'cw', 'cw', 'cw', 'cw', 'cw', 'cw', 'cw']
      >>> q, policy = solve(from_demonstrations(d, shown), d)   # rewards from the demonstration only:
      >>> task.robot_actions[policy[9]]                         # the last step ends them, so it dawdles
      'ccw'
    """
    _check_model(model, decisions, "solve")
    gamma = float(decisions.discount if discount is None else discount)
    if not 0.0 <= gamma <= 1.0:
        raise InputError(f"solve: discount must lie in [0, 1], got {gamma}")
    if not float(tol) > 0 or int(max_iterations) < 1:
        raise InputError(f"solve: tol must be positive and max_iterations at least 1, got {tol} and {max_iterations}")
    valid = np.asarray(decisions.robot_valid, bool)
    valid = valid | ~valid.any(axis=1, keepdims=True)  # a state with no valid action allows all
    step_discount = np.where(np.asarray(decisions.state) < 0, 1.0, gamma)
    q, policy = _value_iteration(
        jnp.asarray(next_action_probs(model), jnp.float32), jnp.asarray(model.successor, jnp.int32),
        jnp.asarray(model.reward, jnp.float32), jnp.asarray(valid), jnp.asarray(~np.asarray(decisions.terminal, bool)),
        jnp.asarray(step_discount, jnp.float32), jnp.asarray(model.demonstrated, jnp.int32), jnp.float32(tol),
        max_iterations=int(max_iterations))
    return q, policy


@partial(jax.jit, static_argnames=("max_iterations",))
def _value_iteration(probs, successor, reward, valid, live, step_discount, demonstrated, tol, max_iterations: int):
    def backup(v):
        q = reward + step_discount[:, None] * jnp.sum(probs * v[successor], axis=-1)
        q = jnp.where(live[:, None], q, 0.0)
        return jnp.where(valid, q, -jnp.inf)

    def cond(carry):
        i, _, delta = carry
        return (i < max_iterations) & (delta > tol)

    def body(carry):
        i, v, _ = carry
        v_new = backup(v).max(axis=-1)
        return i + 1, v_new, jnp.max(jnp.abs(v_new - v))

    v0 = jnp.zeros(probs.shape[0], jnp.float32)
    _, v, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), v0, jnp.float32(jnp.inf)))
    q = backup(v)
    best = q.max(axis=-1, keepdims=True)
    tied = valid & (q >= best - TIE_TOLERANCE * jnp.maximum(1.0, jnp.abs(best)))
    policy = jnp.argmax(jnp.where(tied, demonstrated, -1), axis=-1).astype(jnp.int32)  # first of the most shown
    return q, policy


solve.jitted = _value_iteration


# ------------------------------------------------------------------ measures (issue 10)


def entropy_rate(model: MentalModel, decisions: Decisions, policy, states=None) -> float:
    """The entropy rate of the chain the policy induces on the model (paper Eq. 1), in nats.

    ``H = - sum_z mu(z) sum_z' T(z, pi(z), z') log T(z, pi(z), z')``, with ``mu`` the
    stationary distribution of the chain over decision states.

    A task episode is absorbing, so the chain used for ``mu`` *restarts*: reaching a
    terminal state is taken as returning to ``decisions.start`` (the episode is repeated, as
    training rounds are). ``mu`` is then the long-run share of steps spent in each live
    state, the Cesàro limit from ``start`` (exact: closed classes and absorption
    probabilities by linear solves, float64), so it is defined for any policy, also one
    that never finishes. The entropies are those of ``T`` itself, over the next decision
    states (before the restart). With ``states`` the sum runs over those states only, with
    ``mu`` renormalised over them (the paper's "states that match the preferred sequence of
    configurations").

    Args:
      model: a `MentalModel`.
      decisions: the task's `Decisions`.
      policy: int ``[Z]`` a robot action per decision state (e.g. the person's preferred
        robot actions, or `solve`'s policy).
      states: optional bool ``[Z]`` the states to sum over.

    Returns:
      The entropy rate (0 when the model is certain of the human's next action along the chain).

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("table-carrying"))
      >>> m = initial_model(d)                          # uniform: every branch 1/2
      >>> round(entropy_rate(m, d, np.zeros(11, int)), 4) == round(float(np.log(2)), 4)
      True
    """
    _check_model(model, decisions, "entropy_rate")
    pi = _check_policy(policy, decisions, "entropy_rate")
    num_z = decisions.num_states
    t = transition(model)[np.arange(num_z), pi]  # [Z, Z]
    terminal = np.asarray(decisions.terminal, bool)
    chain = t.copy()
    chain[:, decisions.start] += chain[:, terminal].sum(axis=1)
    chain[:, terminal] = 0.0
    chain[terminal] = 0.0
    chain[terminal, decisions.start] = 1.0  # unreachable under the restart; kept stochastic
    mu = _cesaro_limit(chain, decisions.start)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.where(t > 0, t * np.log(t), 0.0).sum(axis=1)
    if states is not None:
        keep = np.asarray(states, bool)
        if keep.shape != (num_z,):
            raise InputError(f"entropy_rate: states must be bool of shape [{num_z}], got shape {keep.shape}")
        mu = np.where(keep, mu, 0.0)
        if mu.sum() <= 0:
            raise InputError("entropy_rate: the chain never visits the given states")
        mu = mu / mu.sum()
    return float(np.dot(mu, h))


def similarity(decisions: Decisions, policy, sessions) -> np.ndarray:
    """Mental-model similarity (paper Secs. II-C, V-A1): the share of a person's annotated robot actions the policy takes.

    The person annotates a sequence of steps to task completion: a human action and the
    robot action they want with it, on each workbench configuration. The similarity is the
    number of annotated robot actions that match the robot's policy in the same decision
    state, over the number of annotated robot actions (the steps to task completion). Every
    logged step counts, waits included; a human-first task's opening does not (there the
    robot has one possible action).

    Args:
      decisions: the task's `Decisions`.
      policy: int ``[Z]`` the robot's policy (`solve`).
      sessions: the annotated sequences as `coadapt.logs.Sessions`, one session each.

    Returns:
      float64 ``[S]``: the similarity of each annotated sequence.

    Example:
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.tasks import decisions, get_task
      >>> task = get_task("table-carrying")
      >>> d = decisions(task)
      >>> notes = sessions_from_arrays([[4, 5, 6, 7]], [[0, 0, 1, 0]], [[0, 0, 0, 0]], [[True] * 4], [0], task)
      >>> similarity(d, np.zeros(11, int), notes).tolist()   # 3 of its 4 robot actions are cw
      [0.75]
    """
    pi = _check_policy(policy, decisions, "similarity")
    z, a, mask = _robot_steps(decisions, sessions, "similarity")
    steps = mask.sum(axis=1)
    if (steps == 0).any():
        raise InputError(f"similarity: session {sessions.session_ids[int(np.argmin(steps))]!r} has no steps")
    return ((pi[z] == a) & mask).sum(axis=1) / steps


# ------------------------------------------------------------------ helpers


def _uniform_over(valid: np.ndarray) -> np.ndarray:
    """float64 ``[..., H]``: uniform over the True entries of each row (over all where none is)."""
    valid = valid | ~valid.any(axis=-1, keepdims=True)
    return valid / valid.sum(axis=-1, keepdims=True)


def _nonnegative(value, what: str) -> float:
    value = float(value)
    if not (np.isfinite(value) and value >= 0):
        raise InputError(f"{what} must be finite and >= 0, got {value}")
    return value


def _check_prior(prior: np.ndarray, decisions: Decisions) -> np.ndarray:
    shape = np.shape(decisions.successor)
    if prior.shape != shape:
        raise InputError(f"initial_model: prior_probs must have shape [Z, R, H] = {list(shape)}, got {list(prior.shape)}")
    if not np.isfinite(prior).all() or (prior < 0).any():
        raise InputError("initial_model: prior_probs must be finite and >= 0")
    valid = np.asarray(decisions.human_valid, bool)
    off = ~valid & (prior > 1e-9)
    if off.any():
        z, r, h = (int(v) for v in np.argwhere(off)[0])
        raise InputError(f"initial_model: prior_probs[{z}, {r}, {h}] ({decisions.labels[z]}, robot action {r}) puts "
                         f"mass {prior[z, r, h]:.3g} on an invalid human action ({h})")
    live = valid.any(axis=-1)
    sums = prior.sum(axis=-1)
    bad = live & (np.abs(sums - 1.0) > 1e-6)
    if bad.any():
        z, r = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(f"initial_model: prior_probs[{z}, {r}] ({decisions.labels[z]}, robot action {r}) sums to "
                         f"{sums[z, r]:.6g}, not 1")
    return np.where(valid, prior, 0.0)


def _check_model(model: MentalModel, decisions: Decisions, where: str) -> None:
    if np.shape(model.counts) != np.shape(decisions.successor):
        raise InputError(f"{where}: the model is of shape {list(np.shape(model.counts))}, the task's decisions "
                         f"{list(np.shape(decisions.successor))} ([Z, R, H]): another task?")


def _check_policy(policy, decisions: Decisions, where: str) -> np.ndarray:
    pi = np.asarray(policy)
    num_z, num_r = np.shape(decisions.robot_valid)
    if pi.shape != (num_z,) or pi.dtype.kind not in "iu" or (pi < 0).any() or (pi >= num_r).any():
        raise InputError(f"{where}: policy must be int robot actions in [0, {num_r}) of shape [{num_z}], "
                         f"got {pi.dtype} of shape {list(pi.shape)}")
    return pi.astype(np.int64)


def _check_sessions(decisions: Decisions, sessions, where: str) -> None:
    num_z, num_r, num_h = np.shape(decisions.successor)
    num_x = len(sessions.state_labels)
    expected = num_x * num_h + 1 if decisions.human_first else num_x
    if len(sessions.robot_action_labels) != num_r or len(sessions.human_action_labels) != num_h or expected != num_z:
        raise InputError(f"{where}: the sessions ({num_x} states, {len(sessions.robot_action_labels)} robot and "
                         f"{len(sessions.human_action_labels)} human actions) are not of the decisions' task "
                         f"({num_z} decision states, {num_r} robot and {num_h} human actions)")


def _decision_steps(decisions: Decisions, sessions, where: str):
    _check_sessions(decisions, sessions, where)
    z, r, h, mask = decision_steps(decisions, sessions)
    return z.astype(np.int64), r.astype(np.int64), h.astype(np.int64), np.asarray(mask, bool)


def _robot_steps(decisions: Decisions, sessions, where: str):
    """``(z, a, mask)`` int/bool ``[S, T]``: the decision state and robot action of every logged step.

    Unlike `decision_steps` it needs no next human action, so a session's last step
    counts even when the session stops short of the goal. Human-first tasks number their
    decision states ``z = x * H + h`` (`coadapt.tasks.decisions`); that is checked.
    """
    _check_sessions(decisions, sessions, where)
    x = np.asarray(sessions.state, np.int64)
    a = np.asarray(sessions.robot_action, np.int64)
    mask = np.asarray(sessions.mask, bool)
    if decisions.human_first:
        num_h = np.shape(decisions.successor)[2]
        h = np.asarray(sessions.human_action, np.int64)
        z = x * num_h + h
        ok = (np.asarray(decisions.state)[z] == x) & (np.asarray(decisions.human)[z] == h)
        if not ok[mask].all():  # pragma: no cover - a guard on the numbering of coadapt.tasks.decisions
            raise InputError(f"{where}: the decisions do not number their states x * H + h")
    else:
        z = x
    return np.where(mask, z, 0), np.where(mask, a, 0), mask


def _cesaro_limit(chain: np.ndarray, start: int) -> np.ndarray:
    """float64 ``[Z]``: ``lim (1/N) sum_n e_start P^n`` for a stochastic matrix ``P`` (exact).

    The closed communicating classes reachable from ``start`` each get their stationary
    distribution, weighted by the probability that the chain from ``start`` ends up there.
    """
    num = chain.shape[0]
    edges = chain > 0
    reach = np.zeros(num, bool)
    reach[start] = True
    frontier = [start]
    while frontier:
        nxt = np.flatnonzero(edges[frontier].any(axis=0) & ~reach)
        reach[nxt] = True
        frontier = nxt.tolist()
    nodes = np.flatnonzero(reach)
    closure = _transitive_closure(edges[np.ix_(nodes, nodes)])
    # a node is recurrent when every node it reaches reaches it back
    recurrent = np.array([np.all(closure[j] <= closure[:, j]) for j in range(len(nodes))])
    mu = np.zeros(num)
    transient = nodes[~recurrent]
    if recurrent[nodes.tolist().index(start)]:
        entry = {start: 1.0}
    else:
        p_tt = chain[np.ix_(transient, transient)]
        occupancy = np.linalg.solve(np.eye(len(transient)) - p_tt.T, (transient == start).astype(float))
        entry_probs = occupancy @ chain[transient]  # [Z]: probability of first entering each node from transients
        entry = {int(j): float(entry_probs[j]) for j in nodes[recurrent] if entry_probs[j] > 0}
    seen = np.zeros(num, bool)
    for j in nodes[recurrent]:
        if seen[j]:
            continue
        idx = nodes[recurrent][closure[np.searchsorted(nodes, j)][recurrent]]  # the class of j
        seen[idx] = True
        weight = sum(entry.get(int(k), 0.0) for k in idx)
        if weight <= 0:
            continue
        p = chain[np.ix_(idx, idx)]
        a = np.vstack([p.T - np.eye(len(idx)), np.ones((1, len(idx)))])
        b = np.concatenate([np.zeros(len(idx)), [1.0]])
        pi = np.linalg.lstsq(a, b, rcond=None)[0]
        mu[idx] = weight * np.clip(pi, 0.0, None)
    return mu / mu.sum()


def _transitive_closure(edges: np.ndarray) -> np.ndarray:
    """bool ``[N, N]``: ``j`` reachable from ``i`` in zero or more steps."""
    reach = edges | np.eye(len(edges), dtype=bool)
    while True:
        nxt = reach | ((reach.astype(np.int64) @ reach.astype(np.int64)) > 0)
        if np.array_equal(nxt, reach):
            return reach
        reach = nxt
