"""Robustness of the computed policy to a user who deviates (thesis Sec. 5.7.1, Fig. 5-5), simulated.

Leave-one-participant-out on simulated place-and-drill demonstrations
(`coadapt.tasks.simulate_demonstrations`: two types, one hole order per participant,
``deviation`` random joint actions per step). For each left-out participant ``i``, from the
*other* participants only:

1. **types**: the Bayesian mixture of Markov chains (``types_method="svi"``, the shared fit
   pipeline `coadapt.inference.fit`, relabelled draws) or the thesis's plain hard EM
   (``"hard-em"``, `coadapt.models.types_em.hard_em` with 20 restarts and ``refine=False``,
   which also compiles in half the time; one point estimate as a single "draw"), ``K = 2``.
   Each training participant is assigned to their most probable type; a fitted type is
   *named* efficient or safe by the majority true type of its members (reporting only).
2. **rewards**: MaxEnt IRL per fitted type on the demonstrations of its members
   (`coadapt.models.drill_rewards.fit_type_rewards`, ``l2 = 0.01``), each type's MDP with
   the default human model of ``fit_type_rewards`` (counts of the next human action per
   world state, of that type's own steps). Not the chains' human model
   (`coadapt.models.types_policy.human_probs`): a first-order chain over tokens predicts
   the next human action from the robot's token alone, so the safe type "waits after the
   robot waits" one time in three anywhere, the demonstrations' feature expectations are
   then out of the MDP's reach (feature gap ~1), and MaxEnt's weights diverge without
   converging (measured: match rate 0.66 on the safe type, against 1.0 with the counts).
   The learned reward is ``R_k(z, r) = drill_features(z, r) . w_k`` on valid robot actions;
   an invalid drill (no screw there) is no action of the IRL MDP, and in the MOMDP it gets
   a reward below anything a valid plan earns (``R_min - (R_max - R_min) / (1 - gamma) - 1``)
   so the planner never picks it (its effect is ``wait``'s, its features too, so it would
   tie with ``wait`` otherwise).
3. the left-out user's **prior** over the fitted types from their own demonstrations
   (`coadapt.models.types_mixture.new_user_types` with the fit's draws: thesis Eq. 5.1
   integrated over the posterior).

Four robots face the left-out user:

* ``learned``: the type-MOMDP (`coadapt.planning.types_momdp.type_momdp`: the robot's decision
  states, the type hidden) with the IRL rewards and that prior, solved by
  `coadapt.planning.solve` (the belief grid; its one-step-lookahead policy tracks its own
  belief by Bayes' rule on its human model);
* ``hand-coded``: the same MOMDP with the domain expert's rewards
  (`coadapt.tasks.expert_rewards`, each fitted type given the expert's reward of the type it
  is named after) instead of IRL's: thesis Sec. 5.7.2 compares the learned model with "a
  domain expert['s] partition [...] and handcraft[ed] reward function". The partition is the
  fitted one, not the true types: in every fold measured the two agree on all training
  participants (``train_right`` = 1 in ``folds``), and sharing it isolates the rewards (and
  lets both MOMDPs share one compiled solver per fold);
* ``cross-training``: the cross-training MDP learned from the left-out user's own three
  demonstrations (`cross_training_policy`: `coadapt.models.mental_model.from_demonstrations`,
  uniform prior transitions with pre-observation count 1 plus the demonstrations' counts,
  ``R(z, a) += r`` per demonstrated state and action) and its optimal policy by value iteration,
  as the thesis does ("We use the demonstrated sequences of the testing subject as input to
  the cross-training algorithm", Sec. 5.7.1). Its prior knowledge is the thesis's protocol for
  the cross-training algorithm on this task (Sec. 4.2.3, HRI'13 Sec. IV-C; the 18 subjects of
  Sec. 5.7 demonstrated in a role-switched training phase, so by our reading they are that
  experiment's cross-training group, 18 of its 36), the same as
  `coadapt.studies.cross_training`: ``R0`` "clearly different from the participant's
  preference" (``cross_reward="contrary"``: the expert's reward of the type the user is *not*;
  an efficient user's robot starts by waiting until all screws are placed, a safe user's by
  drilling at once), ``r = 5`` (larger than the largest prior cost, 4: "large enough, compared
  to the initial values of R(s, a)", Sec. 4.1.1), discount 0.9 (Sec. 4.2.3). Sec. 5.7.1 does
  not restate these settings; they are the ones the thesis documents for this algorithm and
  these participants. What the MDP knows in a state no demonstration visited is that prior
  and nothing else: which is what Fig. 5-5's deviations ("leading the execution to previously
  unexplored parts of the state-space") probe;
* ``cross-task``: the study's earlier reading of the same algorithm, kept beside it: the task's
  team reward as ``R0``, ``r = 1``, the task's discount. The team reward already prefers
  drilling at once (the efficient preference), so off the demonstrated path this robot acts as
  an efficient user wants, and a safe user's robot is held to waiting by the demonstrated
  rewards it could still reach; it loses only where the user's own demonstrations deviated.
  With ``cross_reward=None`` (no prior reward) a demonstration's deviation that waited in place
  used to become a rewarded self-loop, and the robot never finished (8 of 72 simulated users
  with ``r = 1``); `mental_model.rotation_update` no longer rewards such a standstill
  (`mental_model.standstills`), under any prior: 0 of 72 now;
* ``qmdp``: the QMDP policy (`coadapt.planning.qmdp_policy`) of the learned MOMDP.

**The MOMDPs' human model** (``human_model``): by default each fitted type's counts of the
next human action per world state (`human_probs_from_counts` on its members' steps), the very
model its IRL reward was learned under. The fitted chains' model (``"chains"``,
`coadapt.models.types_policy.human_probs`) predicts the next human action from the robot's
token alone; planned with it, the safe type's IRL reward (which charges every idle step)
meets a human who "waits after the robot waits" one time in three, and for small training
sets the robot drills an unsafe screw to stop idling (measured, 8 participants: one safe
user of four, preference -7.37 instead of -5.30). With 17 training participants both give
the same policies. The chains still cluster the participants and give the user's prior.

**The simulated user** (thesis 5.7.1): with probability ``1 - eps`` the left-out person
replays the placing action they demonstrated in the current world state, with probability
``eps`` a random one (`coadapt.robots.decision_rollout.replaying_user`). ``random_actions``
is the thesis's "random *placing* action": a uniform valid ``place_*`` (falling back to
``wait`` only when every hole is full). With waits among the random actions, every robot
loses the same from the person's own dawdling, which is not what Fig. 5-5 measures
(`tests/test_mental_model.py` records this for the team reward); `robustness_study` takes
``random_actions=None`` for that variant.

**The measures**: the discounted return of one task execution under

* ``preference``: the reward of the user's *true* type as the expert wrote it
  (``expert_rewards(d)[true type]``: the team reward plus the type's preference, an idle
  robot costs the efficient user 1, a drill while a hole is empty costs the safe user 3),
  which is what "aligned to the human preference" means;
* ``team``: the task's reward (-1 per step, -1 per invalid action). Placing-only deviations
  leave it almost unchanged for every robot that drills what is placed, so it shows little
  of Fig. 5-5's robot-caused degradation.

Returns follow `coadapt.robots.decision_rollout`: the opening (the robot waiting for the
first human action) is not a step, is not discounted and earns 0.

**Evaluation is exact** (no Monte Carlo): the fixed cross-training policy by
`decision_values` (a linear solve); a belief-tracking MOMDP policy by `tree_value`, which
enumerates the user's branches breadth first, merging histories that reach the same decision
state with the same policy state (belief), and bounds what is left past ``max_depth`` (or
pruned past ``max_nodes``) by ``mass * gamma^t * max|R| / (1 - gamma)``; with placing-only
deviations the tree is finite and the bound is 0. ``evaluation="monte-carlo"`` uses
`coadapt.planning.evaluate_policy` on a *world* MOMDP with one hidden value (the simulated
user's action probabilities and the measure's reward) instead, ``num_episodes`` episodes,
and reports its standard error (a check of the exact values; a MOMDP discounts its first
step, the opening, so its values are divided by ``gamma``).

Intervals: per robot and ``eps``, the mean over the left-out participants and a 95% Student-t
interval over them; the same for paired differences between robots (``differences``).

**Measured** (`benchmarks/robustness_study.py --seed 0 1 2 3`: four studies of 18 participants,
3 demonstrations each, 72 left-out users pooled; types by SVI; eps 0 .. 0.5, exact evaluation;
preference reward; mean [95% Student-t interval over users]; shared 2-core CPU under load):

* demonstrations with 5% deviations (the default): learned = hand-coded = QMDP -4.075
  [-4.365, -3.786] at eps 0 and -4.077 at 0.5 (learned - hand-coded at 0.5: -0.002 [-0.006,
  0.002]; one fold of 72 differs). ``cross-training`` -4.201 [-4.493, -3.908] at eps 0, -5.080
  [-5.196, -4.964] at 0.5; its own change from eps 0 to 0.5 is -0.879 [-1.083, -0.676] per user
  (39 of 72 lose: all 36 efficient users, -1.73 each on average, and 3 safe ones, -0.49);
  cross-training - learned -0.125 [-0.234, -0.017] at eps 0, -1.002 [-1.237, -0.767] at 0.5.
  It is below the learned robot at eps 0 for 5 of 72 users, each by 1.76 to 1.93, because the
  MDP repeats a deviation of the user's own demonstrations: 4 efficient users whose robot once
  waited a step (a random joint action) before a drill, a detour worth e.g.
  ``(-1 + 5) + 0.9 (-1 + 5) = 7.6`` against ``-4 + 2 * 5 = 6`` for the drill shown twice (the
  safe prior charges a drill in the step that placed the last screw 3), and a safe user two of
  whose three demonstrations drilled in the step that placed the last screw. Before `mental_model.standstills` (a wait with every hole full,
  both waiting, was rewarded: ``R = R0 + 5 > 0`` on a self-loop, and the robot never
  finished) it was -6.119 [-7.575, -4.662] at eps 0 and -6.960 at 0.5, 13 users below the
  learned robot at eps 0, 8 of them never finishing. Fig. 5-5 shows no gap at eps 0; its real demonstrations had no
  random joint actions.
  ``cross-task``: -4.127 at eps 0, -4.189 at 0.5, change -0.062 [-0.107, -0.017] (9 of 72 lose).
  Wall 225 s for the four studies (115, 21, 49, 35 s; the first compiles).
* demonstrations without deviations (``--deviation 0``): learned = hand-coded = QMDP =
  ``cross-task`` -4.075 at every eps; ``cross-training`` -4.075 at eps 0 (no difference), then
  -4.275, -4.463, -4.640, -4.804, -4.957 [-5.038, -4.877] at 0.5; cross-training - learned at
  0.5 -0.882 [-1.091, -0.673], every efficient user losing 1.76 and no safe one. This is
  Fig. 5-5's shape: equal without deviations, the MDP degrading as the user leaves the
  demonstrated states, the MOMDPs flat. Unchanged by `mental_model.standstills` (clean
  demonstrations never wait with every hole full). Wall 302 s (161, 75, 35, 28 s).
* Why safe users with clean demonstrations do not lose under either prior: once a hole is drilled while another is
  empty, no demonstrated (rewarded) state of a safe demonstrator can be reached again, so the
  value of waiting exceeds that of drilling whatever ``R0`` says; an efficient user's
  demonstrated states are left for good by any random placing, and there only ``R0`` speaks.
* Earlier measurements with ``cross_reward="task"`` (now ``cross-task``), hard EM, seeds 1-3:
  learned - hand-coded 0 but for one fold; cross-task - learned at eps 0 / 0.5: -0.107 / -0.143,
  0 / 0, -0.100 / -0.253. ``random_actions=None`` (random waits too): every robot loses with eps
  (at eps 0.5: learned and QMDP -4.819, cross-task -4.854, hand-coded -5.009).
* Monte Carlo (`evaluate_policy`, 2000 episodes) agrees with the exact values within its
  standard errors (|z| <= 1.9 on 8 checks with random waits); it took 270 s where the exact
  evaluation takes a few.
* Under the team reward the MOMDPs are flat, ``cross-task`` is flat (it drills as soon as it
  can), and ``cross-training`` falls (0.5: -4.509 against -4.112 at eps 0 with 5% deviations,
  -4.488 against -4.075 without): its waiting costs the efficient user steps.
* The thesis's other settings, and ours: its simulated user replays "the actual action taken
  by the testing human subject" with probability ``1 - eps``, ours the action they
  demonstrated in the current world state (random where they never were, which adds to eps
  once off the path); it ran 100 executions per subject, we take the exact expectation; its
  "accumulated reward" does not say which reward or discount, ours is the discounted return of
  the user's true type's expert reward (a robot in a rewarded loop never finishes, so an
  undiscounted sum would not exist); the pre-observation count does not matter here
  (measured: 0, 1 and 5 give the same returns at every eps, clean demonstrations, seeds 0 and 1).

Letters: P participants, F folds (left-out participants), E eps values, K types, Z decision states, R robot actions,
H human actions, N tree nodes.
"""

from __future__ import annotations

import time
import warnings
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from coadapt.errors import ConvergenceWarning, InputError
from coadapt.logs import take_participants
from coadapt.models import mental_model, types_em
from coadapt.models.drill_rewards import FEATURES, drill_features, fit_type_rewards, human_probs_from_counts
from coadapt.models.types_data import JointCounts, joint_counts, take_rows
from coadapt.models.types_mixture import new_user_types
from coadapt.planning import MOMDP, evaluate_policy, qmdp_policy, solution_policy, solve, validate_momdp
from coadapt.planning.types_momdp import type_momdp
from coadapt.pytrees import join_static, split_static
from coadapt.robots.decision_rollout import decision_values, replaying_user
from coadapt.tasks import decision_steps, decisions, expert_rewards, get_task, simulate_demonstrations
from coadapt.tasks.drill import TYPES

ROBOTS = ("learned", "hand-coded", "cross-training", "cross-task", "qmdp")
"""The robots compared, in the order of the result's tables."""
MEASURES = ("preference", "team")
"""The accumulated rewards: the user's true type's (expert) reward, and the task's team reward."""
PLACING = ("place_A", "place_B", "place_C")
"""The thesis's "random placing action" (the default ``random_actions``)."""
TYPES_METHODS = ("svi", "hard-em")
HUMAN_MODELS = ("chains", "counts")
CROSS_REWARDS = ("contrary", "task", None)
"""The cross-training MDP's prior reward: the other type's expert reward (thesis Sec. 4.2.3), the team reward, none."""
"""The MOMDPs' human model: the fitted Markov chains, or each fitted type's counts (IRL's model)."""
DIFFERENCES = (("learned", "hand-coded"), ("cross-training", "learned"), ("cross-training", "hand-coded"),
               ("cross-task", "learned"), ("qmdp", "learned"))
"""The paired differences reported (first minus second)."""
DEFAULT_EPS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)


# ------------------------------------------------------------------ exact evaluation of a belief policy


@partial(jax.jit, static_argnames=("static",))
def _expand(arrays, static, states, z, successor):
    """Per node: the policy's action and its state after each branch (``[N]`` and ``[N, H]`` trees)."""
    policy = join_static(arrays, static)
    num_h = successor.shape[-1]
    a = jax.vmap(policy.act)(states, z)

    def after(state, x, act):
        return jax.vmap(lambda h: policy.update(state, x, act, h, jnp.int32(0)))(jnp.arange(num_h, dtype=jnp.int32))

    return a, jax.vmap(after)(states, z, a)


def _node_keys(z, states, decimals: int) -> np.ndarray:
    """float64 ``[N, 1 + F]``: what identifies a node (state, rounded policy-state leaves), for merging."""
    cols = [np.asarray(z, np.float64)[:, None]]
    for leaf in jax.tree_util.tree_leaves(states):
        v = np.asarray(leaf, np.float64).reshape(len(cols[0]), -1)
        cols.append(np.round(np.where(np.isfinite(v), v, -1e30), decimals))
    return np.concatenate(cols, axis=1)


def tree_value(policy, d, human_probs, reward, *, max_depth: int = 300, max_nodes: int = 4096, tol: float = 1e-10,
               decimals: int = 6) -> tuple[float, float]:
    """The exact value of a belief-tracking policy against a simulated person, by enumerating their branches.

    ``V = sum over histories of P(history) sum_t gamma_t reward[z_t, a_t, h_t]`` with the robot's
    ``a_t = policy.act(state_t, z_t)``, the person's next action ``h_t ~ human_probs[z_t, a_t]``,
    ``state_{t+1} = policy.update(state_t, z_t, a_t, h_t, 0)`` (the policy tracks *its own*
    model's belief), and the discount of `coadapt.robots.decision_rollout` (1 at the opening,
    which is not a step). Level by level (breadth first), nodes with the same decision state
    and the same policy state (to ``decimals``) are merged, their probabilities added; terminal
    states end a branch. What is left after ``max_depth`` levels, and the mass of the
    least probable nodes pruned to keep ``max_nodes``, is bounded by
    ``mass * gamma_t * max|reward| / (1 - gamma)``.

    Args:
      policy: a `coadapt.planning.Policy` whose observed states are the decision states
        (e.g. of a `coadapt.planning.types_momdp.type_momdp`).
      d: the task's `coadapt.tasks.Decisions`.
      human_probs: float ``[Z, R, H]`` the simulated person (e.g. `replaying_user`).
      reward: float ``[Z, R]`` or ``[Z, R, H]`` the reward to accumulate, or ``[M, Z, R, H]``
        several at once (one pass).
      max_depth, max_nodes, tol: the truncation (a node of probability below ``tol`` is dropped
        into the bound), decimals: the merging precision.

    Returns:
      ``(value, bound)``: the value and a bound on its truncation error (0: exact); floats, or
      float64 ``[M]`` each for a stack of rewards.

    Example:
      >>> import numpy as np
      >>> from coadapt.planning import fixed_policy
      >>> from coadapt.planning.types_momdp import type_momdp
      >>> from coadapt.robots import decision_values
      >>> from coadapt.tasks import decisions, get_task
      >>> task = get_task("place-and-drill"); d = decisions(task)
      >>> m = type_momdp(task, np.full((1, 8), 1 / 8), np.full((1, 8, 8), 1 / 8), np.zeros((1, 109, 4)), [1.0])
      >>> wait = np.full(109, 3)
      >>> probs = np.where(d.human_valid, 1.0, 0.0); probs /= np.maximum(probs.sum(-1, keepdims=True), 1)
      >>> probs[~probs.any(-1)] = 0.25
      >>> v, bound = tree_value(fixed_policy(m, wait), d, probs, d.reward, max_depth=40)
      >>> bool(abs(v - decision_values(d, wait, probs)[d.start]) <= bound + 1e-5)
      True
    """
    num_z, num_r, num_h = np.shape(d.successor)
    probs = np.asarray(human_probs, np.float64)
    table = np.asarray(reward, np.float64)
    single = table.ndim < 4
    if table.shape == (num_z, num_r):
        table = np.repeat(table[:, :, None], num_h, axis=2)
    table = table.reshape((-1,) + table.shape[-3:])  # [M, Z, R, H]
    if probs.shape != (num_z, num_r, num_h) or table.shape[1:] != (num_z, num_r, num_h):
        raise InputError(f"tree_value: human_probs must be [Z, R, H] = {[num_z, num_r, num_h]} and reward [Z, R], "
                         f"[Z, R, H] or [M, Z, R, H], got {list(probs.shape)} and {list(np.shape(reward))}")
    successor = np.asarray(d.successor, np.int64)
    terminal = np.asarray(d.terminal, bool)
    opening = np.asarray(d.state) < 0
    gamma = float(d.discount)
    r_max = np.abs(table).max(axis=(1, 2, 3))  # [M]
    arrays, static = split_static(policy)
    # the policy states live on the host between levels (NumPy indexing compiles nothing)
    states = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[None], policy.start(policy.init()))
    z = np.array([d.start], np.int64)
    mass = np.ones(1)
    disc = np.ones(1)
    value, lost = np.zeros(len(table)), 0.0  # lost: the discounted mass cut off
    succ_j = jnp.asarray(d.successor, jnp.int32)
    for _ in range(int(max_depth)):
        if len(z) == 0:
            break
        size = max(64, 1 << int(np.ceil(np.log2(len(z)))))  # padded: a few compiled sizes only
        pad = size - len(z)
        padded = jax.tree_util.tree_map(lambda leaf: np.concatenate([leaf, np.repeat(leaf[:1], pad, axis=0)]), states)
        a, after = _expand(arrays, static, padded, np.pad(z, (0, pad)).astype(np.int32), succ_j)
        a = np.asarray(a, np.int64)[: len(z)]
        after = jax.tree_util.tree_map(np.asarray, after)
        p = probs[z, a]  # [N, H]
        value += np.einsum("n,nh,mnh->m", mass * disc, p, table[:, z, a])
        step = np.where(opening[z], 1.0, gamma)
        child_z = successor[z, a]  # [N, H]
        child_mass = mass[:, None] * p
        rows, cols = np.nonzero((child_mass > 0) & ~terminal[child_z])
        if len(rows) == 0:
            z = z[:0]
            break
        child_states = jax.tree_util.tree_map(lambda leaf: leaf[rows, cols], after)
        cz, cm, cd = child_z[rows, cols], child_mass[rows, cols], (disc * step)[rows]
        keys = np.concatenate([_node_keys(cz, child_states, decimals), cd[:, None]], axis=1)
        unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        merged = np.zeros(len(unique))
        np.add.at(merged, np.asarray(inverse).reshape(-1), cm)
        z, mass, disc = cz[first], merged, cd[first]
        states = jax.tree_util.tree_map(lambda leaf: leaf[first], child_states)
        small = mass < tol
        if len(z) > max_nodes:
            small |= mass < np.sort(mass)[-max_nodes]
        if small.any():
            lost += float(np.sum(mass[small] * disc[small]))
            z, mass, disc = z[~small], mass[~small], disc[~small]
            states = jax.tree_util.tree_map(lambda leaf: leaf[~small], states)
    if len(z):
        lost += float(np.sum(mass * disc))
    bound = lost * r_max / (1.0 - gamma)
    return (float(value[0]), float(bound[0])) if single else (value, bound)


# ------------------------------------------------------------------ the pieces of one fold


def _point_draws(weights, start, transition) -> dict:
    """One point estimate as a single draw for `new_user_types`."""
    return {"weights": jnp.asarray(weights)[None], "start": jnp.asarray(start)[None],
            "transition": jnp.asarray(transition)[None]}


def _fit_types(train, counts: JointCounts, task, method: str, seed: int, svi_steps: int, svi_draws: int):
    """``(start [K, V], transition [K, V, V], draws, members [P])`` fitted on the training participants ``counts``.

    ``members``: each training participant's most probable type (hard EM: its assignment;
    SVI: the argmax of the posterior mean of ``type_probs``).
    """
    if method == "hard-em":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            em = types_em.hard_em(counts, 2, seed=seed, refine=False)  # the thesis's plain hard EM
        start, transition = np.asarray(em.start, np.float64), np.asarray(em.transition, np.float64)
        return start, transition, _point_draws(em.weights, em.start, em.transition), np.asarray(em.assignment, np.int64)
    from coadapt.inference import fit

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        idata = fit(train, task, "types", num_types=2, method="svi", svi_steps=svi_steps, draws=svi_draws, seed=seed,
                    progress=False, prior_draws=0, step_log_likelihood=False)
    post = idata.posterior
    flat = {name: np.asarray(post[name].values, np.float64).reshape((-1,) + post[name].shape[2:])
            for name in ("weights", "start", "transition")}
    members = np.argmax(post["type_probs"].mean(("chain", "draw")).values, axis=1).astype(np.int64)
    return flat["start"].mean(0), flat["transition"].mean(0), {k: jnp.asarray(v) for k, v in flat.items()}, members


def _names(members: np.ndarray, truth: np.ndarray, num_types: int = 2) -> np.ndarray:
    """int ``[K]``: each fitted type's name (0 efficient, 1 safe) by the majority true type of its members.

    A type without members is named after the type the others' names lack (or the majority's opposite).
    """
    names = np.full(num_types, -1)
    for k in range(num_types):
        held = truth[members == k]
        if len(held):
            names[k] = int(np.bincount(held, minlength=2).argmax())
    for k in np.flatnonzero(names < 0):
        taken = set(names[names >= 0].tolist())
        names[k] = next((t for t in (0, 1) if t not in taken), 0)
    return names


def learned_rewards(d, weights) -> np.ndarray:
    """float64 ``[K, Z, R]``: ``drill_features . w_k`` on valid robot actions, a prohibitive reward on invalid ones.

    An invalid drill has the features (and effect) of ``wait``; it is no action of the IRL MDP,
    so it gets ``R_min - (R_max - R_min) / (1 - gamma) - 1``: worse than any valid plan.

    Example:
      >>> from coadapt.tasks import decisions, get_task
      >>> d = decisions(get_task("place-and-drill"))
      >>> r = learned_rewards(d, [[-1.0, 0.0, 0.0, 0.0]])   # the step cost only
      >>> z = d.labels.index("EEE|place_A")
      >>> r[0, z].round(6).tolist()   # drill A, drill B and C (invalid: -1 - (0 - -1) / 0.05 - 1), wait
      [-1.0, -22.0, -22.0, -1.0]
    """
    w = np.atleast_2d(np.asarray(weights, np.float64))
    reward = np.einsum("zrf,kf->kzr", drill_features(d), w)
    valid = np.broadcast_to(np.asarray(d.robot_valid, bool), reward.shape)
    low, high = reward[valid].min(), reward[valid].max()
    worst = low - (high - low) / (1.0 - float(d.discount)) - 1.0
    return np.where(valid, reward, worst)


def _world(d, probs, reward) -> MOMDP:
    """A MOMDP with one hidden value: the simulated person's branches and the measure's reward ``[Z, R]``."""
    num_z, num_r, num_h = np.shape(d.successor)
    return MOMDP(
        successor=jnp.asarray(d.successor, jnp.int32), branch_prob=jnp.asarray(probs[..., None], jnp.float32),
        observation=jnp.ones((num_z, num_r, 1, 1), jnp.float32), reward=jnp.asarray(reward[..., None], jnp.float32),
        terminal=jnp.asarray(d.terminal), discount=jnp.asarray(d.discount, jnp.float32),
        initial_state=jnp.asarray(d.start, jnp.int32), initial_belief=jnp.ones(1, jnp.float32))


def interval(values, level: float = 0.95) -> tuple[float, tuple[float, float]]:
    """``(mean, (lo, hi))``: the mean of ``values`` and its Student-t interval (over participants).

    Example:
      >>> mean, (lo, hi) = interval([1.0, 2.0, 3.0])
      >>> mean, round(lo, 3), round(hi, 3)
      (2.0, -0.484, 4.484)
    """
    v = np.asarray(values, np.float64).reshape(-1)
    mean = float(v.mean())
    if len(v) < 2:
        return mean, (float("nan"), float("nan"))
    half = float(scipy.stats.t.ppf(0.5 + level / 2, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
    return mean, (mean - half, mean + half)


# ------------------------------------------------------------------ the study


def _check_options(num_participants, num_demonstrations, deviation, eps_grid, types_method, evaluation, human_model):
    if int(num_participants) < 4:
        raise InputError(f"robustness_study: num_participants {num_participants}: at least 4 (two per type)")
    if int(num_demonstrations) < 1 or not 0.0 <= float(deviation) <= 1.0:
        raise InputError(f"robustness_study: num_demonstrations >= 1 and deviation in [0, 1] expected, "
                         f"got {num_demonstrations} and {deviation}")
    eps = np.asarray(eps_grid, np.float64).reshape(-1)
    if len(eps) == 0 or (eps < 0).any() or (eps > 1).any():
        raise InputError(f"robustness_study: eps_grid must be values in [0, 1], got {list(eps_grid)}")
    if types_method not in TYPES_METHODS:
        raise InputError(f"robustness_study: types_method {types_method!r} "
                         f"(expected one of: {', '.join(TYPES_METHODS)})")
    if human_model not in HUMAN_MODELS:
        raise InputError(f"robustness_study: human_model {human_model!r} (expected one of: {', '.join(HUMAN_MODELS)})")
    if evaluation not in ("exact", "monte-carlo"):
        raise InputError(f"robustness_study: evaluation {evaluation!r} (expected 'exact' or 'monte-carlo')")
    return eps


def _counts_branches(d, train, members, num_types: int = 2) -> np.ndarray:
    """float ``[Z, R, H, K]``: each fitted type's human model from its members' steps (`human_probs_from_counts`)."""
    z, r, h, mask = decision_steps(d, train)
    rows = members[np.asarray(train.participant)]
    probs = [human_probs_from_counts(d, z[rows == k], r[rows == k], h[rows == k], mask[rows == k])
             for k in range(num_types)]
    return np.stack(probs, axis=-1)


def cross_training_policy(d, me, own_type: int, cross_reward="contrary", r: float = 5.0, discount: float | None = 0.9,
                          pre_observation_count: float = 1.0) -> np.ndarray:
    """int64 ``[Z]``: the cross-training robot of one user, from their demonstrations (module docstring).

    `mental_model.from_demonstrations` (transitions: uniform prior with ``pre_observation_count``
    plus the demonstrations' counts; rewards: the prior ``R0`` plus ``r`` per demonstrated
    state and action), solved by value iteration with ``discount`` (``None``: the task's).
    ``R0``: ``"contrary"``, the expert's reward of the type the user is *not*
    (``expert_rewards(d)[1 - own_type]``, the thesis's "clearly different from the
    participant's preference", Sec. 4.2.3); ``"task"``, the team reward; ``None``, zero.

    Example:
      >>> import jax
      >>> from coadapt.tasks import decisions, get_task, simulate_demonstrations
      >>> task = get_task("place-and-drill"); d = decisions(task)
      >>> me, _ = simulate_demonstrations(task, ["efficient"], jax.random.PRNGKey(0), 3, deviation=0.0, order=[[0, 1, 2]])
      >>> pi = cross_training_policy(d, me, 0)   # an efficient user: the prior is the safe expert's reward
      >>> [task.robot_actions[pi[d.labels.index(z)]] for z in ("EEE|place_A", "EEE|place_C")]   # shown; never shown
      ['drill_A', 'wait']
      >>> pi = cross_training_policy(d, me, 0, "task", r=1.0, discount=None)   # the team reward as prior
      >>> task.robot_actions[pi[d.labels.index("EEE|place_C")]]
      'drill_C'
    """
    if cross_reward not in CROSS_REWARDS:
        raise InputError(f"cross_training_policy: cross_reward {cross_reward!r} (expected 'contrary', 'task' or None)")
    prior = expert_rewards(d)[1 - int(own_type)] if cross_reward == "contrary" else cross_reward
    model = mental_model.from_demonstrations(d, me, pre_observation_count=pre_observation_count, r=float(r),
                                             initial_reward=prior)
    return np.asarray(mental_model.solve(model, d, discount=discount)[1], np.int64)


def _fold_robots(i, sessions, counts, truth, task, d, expert, *, types_method, human_model, seed, svi_steps, svi_draws,
                 resolution, qmdp, irl_l2, cross_reward, cross_r, cross_discount):
    """The robots of fold ``i`` (participant ``i`` left out) and what the fold learned."""
    num_p = len(truth)
    rest = np.flatnonzero(np.arange(num_p) != i)
    train, me = take_participants(sessions, rest), take_participants(sessions, [i])
    train_counts, my_counts = take_rows(counts, rest), take_rows(counts, [i])
    times = {}
    t0 = time.perf_counter()
    start, transition, draws, members = _fit_types(train, train_counts, task, types_method, seed + i, svi_steps,
                                                    svi_draws)
    names = _names(members, truth[rest])
    prior = np.asarray(new_user_types(my_counts, draws)[0][0], np.float64)
    prior = prior / prior.sum()
    times["types"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        irl = fit_type_rewards(task, train, members, jax.random.PRNGKey(seed + i), method="maxent", l2=irl_l2)
    weights = np.zeros((2, irl.weights.shape[1]))
    for k in range(2):  # a fitted type without members takes the other's reward
        weights[k] = irl.weights[irl.types.index(k) if k in irl.types else 0]
    times["irl"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    labels = tuple(TYPES[n] for n in names)
    learned = type_momdp(task, start, transition, learned_rewards(d, weights), prior, type_labels=labels)
    hand = type_momdp(task, start, transition, expert[names], prior, type_labels=labels)
    if human_model == "counts":
        branches = jnp.asarray(_counts_branches(d, train, members), jnp.float32)
        learned, hand = learned._replace(branch_prob=branches), hand._replace(branch_prob=branches)
        validate_momdp(learned)
    sol = solve(learned, resolution, progress=False, lower_bound=False)
    robots = {"learned": solution_policy(sol, learned)}
    robots["hand-coded"] = solution_policy(solve(hand, resolution, progress=False, lower_bound=False), hand)
    own = int(truth[i])  # the user's stated preference: what the thesis's prior knowledge was chosen against
    robots["cross-training"] = cross_training_policy(d, me, own, cross_reward, cross_r, cross_discount)
    robots["cross-task"] = cross_training_policy(d, me, own, "task", 1.0, None)
    if qmdp:
        robots["qmdp"] = qmdp_policy(learned)
    times["plan"] = time.perf_counter() - t0
    info = {
        "names": list(labels),
        "train_right": float(np.mean(names[members] == truth[rest])),
        "prior": prior.tolist(),
        "prior_true": float(prior[names == own].sum()),
        "assigned_right": bool(names[int(np.argmax(prior))] == own),
        "irl_weights": weights.tolist(),
        "irl_match": [float(m.rate) for m in irl.matches],
        "irl_converged": [bool(getattr(f, "converged", True)) for f in irl.fits],
        "learned_value": float(sol.value),
    }
    return robots, me, info, times


def _evaluate(robot, d, user, rewards, evaluation, key, num_episodes, horizon, max_depth):
    """``(values [M], errors [M])`` of one robot against one simulated person (module docstring)."""
    if evaluation == "exact":
        if isinstance(robot, np.ndarray):
            values = np.array([decision_values(d, robot, user, reward=r)[d.start] for r in rewards])
            return values, np.zeros(len(rewards))
        return tree_value(robot, d, user, rewards, max_depth=max_depth)
    from coadapt.planning import fixed_policy

    values, errors = [], []
    for m, r in enumerate(rewards):
        world = _world(d, user, (user * r).sum(-1))  # the expected reward of the step over the person's branch
        policy = fixed_policy(world, robot) if isinstance(robot, np.ndarray) else robot
        v = evaluate_policy(world, policy, jax.random.fold_in(key, m), int(num_episodes), horizon=horizon)
        values.append(v.mean / float(d.discount))  # the world MOMDP discounts the opening
        errors.append(v.stderr / float(d.discount))
    return np.array(values), np.array(errors)


def robustness_study(num_participants: int = 18, num_demonstrations: int = 3, deviation: float = 0.05,
                     eps_grid=DEFAULT_EPS, *, seed: int = 0, types_method: str = "svi", human_model: str = "counts",
                     cross_reward="contrary", cross_r: float = 5.0, cross_discount: float | None = 0.9,
                     random_actions=PLACING,
                     evaluation: str = "exact", num_episodes: int = 4000, horizon: int | None = None,
                     max_depth: int = 300, resolution: int = 10, svi_steps: int = 2000, svi_draws: int = 400,
                     qmdp: bool = True, irl_l2: float = 0.01, folds=None, progress: bool = False) -> dict:
    """Thesis Fig. 5-5 by simulation: leave-one-participant-out, four robots, a user deviating with probability eps.

    See the module docstring for the fold, the robots, the simulated user and the measures.
    Participants alternate types (0 efficient, 1 safe, 0, ...); each has one hole order.

    Args:
      num_participants: P (at least 4).
      num_demonstrations: demonstrations per participant.
      deviation: the per-step probability of a random joint action in the demonstrations.
      eps_grid: the probabilities of a random placing action in the simulated execution.
      seed: the study's seed (the demonstrations; fold ``i``'s fits use ``seed + i``).
      types_method: ``"svi"`` (the Bayesian mixture) or ``"hard-em"``.
      human_model: the MOMDPs' branch probabilities: ``"counts"`` (each fitted type's
        `human_probs_from_counts`, the model its IRL reward was learned under) or ``"chains"``
        (the fitted Markov chains, `coadapt.models.types_policy.human_probs`); module docstring.
      cross_reward: the cross-training MDP's prior reward (`cross_training_policy`):
        ``"contrary"`` (the thesis's protocol: the expert's reward of the type the user is not),
        ``"task"`` (the team reward) or ``None`` (demonstrations only).
      cross_r, cross_discount: its reward increment per demonstrated state and action (5:
        larger than the largest prior cost, 4, as thesis Sec. 4.1 asks) and its value
        iteration's discount (0.9, thesis Sec. 4.2.3; ``None``: the task's). The
        ``cross-task`` robot is always the earlier reading: team reward, ``r = 1``, the task's
        discount.
      random_actions: the simulated user's random actions (`replaying_user`; ``None``: any valid one).
      evaluation: ``"exact"`` (default) or ``"monte-carlo"`` (`evaluate_policy`, ``num_episodes``
        episodes, ``horizon`` steps; a check).
      max_depth: the exact evaluation's depth limit (its bound covers the rest).
      resolution: the belief grid of `coadapt.planning.solve`.
      svi_steps, svi_draws: the SVI fit's steps and guide draws.
      qmdp: also evaluate QMDP on the learned MOMDP.
      irl_l2: MaxEnt IRL's L2 penalty.
      folds: the participants to leave out (default: all; every participant is still simulated
        and trains the other folds).
      progress: a line per fold on stderr.

    Returns:
      A dict (JSON-ready lists):

      * ``eps`` ``[E]``, ``robots``, ``measures``, ``settings``;
      * ``results[measure][robot]``: ``mean [E]``, ``ci95 [E, 2]`` (Student-t over the left-out
        participants), ``values [F, E]`` per left-out participant, ``error [F, E]`` (exact: the
        truncation bound, 0 when the tree is finite; Monte Carlo: the standard error);
      * ``differences[measure]["a - b"]``: the paired differences' ``mean``, ``ci95``, ``values``;
      * ``participants``: every participant's ``type`` and hole ``order``, and per fold what was
        learned (``folds``: the participant, fitted type names, the share of training
        participants whose type is named right, the user's prior and its mass on their true
        type, IRL weights over `FEATURES` and match rates, the learned MOMDP's value);
      * ``seconds``: wall time by phase, and in total.

    Example (a reduced study; it compiles hard EM, IRL and the solver, ~1 min, so skipped here;
    `tests/test_robustness.py` runs it):

      >>> out = robustness_study(6, eps_grid=(0.0, 0.5), types_method="hard-em")   # doctest: +SKIP
      >>> out["results"]["preference"]["cross-training"]["mean"]                  # doctest: +SKIP
    """
    eps = _check_options(num_participants, num_demonstrations, deviation, eps_grid, types_method, evaluation,
                         human_model)
    if cross_reward not in CROSS_REWARDS:
        raise InputError(f"robustness_study: cross_reward {cross_reward!r} (expected 'contrary', 'task' or None)")
    if not np.isfinite(float(cross_r)) or (cross_discount is not None and not 0.0 <= float(cross_discount) <= 1.0):
        raise InputError(f"robustness_study: cross_r must be finite and cross_discount in [0, 1] or None, "
                         f"got {cross_r} and {cross_discount}")
    num_p = int(num_participants)
    left_out = np.arange(num_p) if folds is None else np.asarray(folds, np.int64).reshape(-1)
    if (len(left_out) == 0 or (left_out < 0).any() or (left_out >= num_p).any()
            or len(set(left_out.tolist())) < len(left_out)):
        raise InputError(f"robustness_study: folds must be distinct participants in 0..{num_p - 1}, got {folds}")
    began = time.perf_counter()
    task = get_task("place-and-drill")
    d = decisions(task)
    expert = expert_rewards(d)
    kinds = np.arange(num_p) % 2
    sessions, truth = simulate_demonstrations(task, kinds, jax.random.PRNGKey(seed), int(num_demonstrations),
                                              float(deviation), order="per-participant")
    truth_types = np.asarray(truth.type, np.int64)
    counts = joint_counts(sessions, task)
    robots_used = tuple(r for r in ROBOTS if qmdp or r != "qmdp")
    team = np.asarray(d.reward, np.float64)
    seconds = {"types": 0.0, "irl": 0.0, "plan": 0.0, "evaluate": 0.0}
    num_f = len(left_out)
    values = {m: {r: np.zeros((num_f, len(eps))) for r in robots_used} for m in MEASURES}
    errors = {m: {r: np.zeros((num_f, len(eps))) for r in robots_used} for m in MEASURES}
    fold_info = []
    key = jax.random.PRNGKey(seed + 10_000)
    for j, i in enumerate(left_out.tolist()):
        robots, me, info, times = _fold_robots(
            i, sessions, counts, truth_types, task, d, expert, types_method=types_method, human_model=human_model,
            seed=seed, svi_steps=svi_steps, svi_draws=svi_draws, resolution=resolution, qmdp=qmdp, irl_l2=irl_l2,
            cross_reward=cross_reward, cross_r=cross_r, cross_discount=cross_discount)
        for k, v in times.items():
            seconds[k] += v
        fold_info.append({"participant": int(i), **info})
        t0 = time.perf_counter()
        preference = np.repeat(expert[truth_types[i]][:, :, None], team.shape[2], axis=2)
        rewards = np.stack([preference, team])  # MEASURES' order
        for e, value in enumerate(eps):
            user = replaying_user(d, me, float(value), random_actions=random_actions)
            for r in robots_used:
                v, err = _evaluate(robots[r], d, user, rewards, evaluation, jax.random.fold_in(key, i * 1000 + e),
                                   num_episodes, horizon, max_depth)
                for m, measure in enumerate(MEASURES):
                    values[measure][r][j, e] = v[m]
                    errors[measure][r][j, e] = err[m]
        seconds["evaluate"] += time.perf_counter() - t0
        if progress:
            import sys

            print(f"[robustness] fold {j + 1}/{num_f} (participant {i}, {TYPES[truth_types[i]]}): "
                  f"types {info['names']}, "
                  f"prior on own type {info['prior_true']:.3f}; "
                  + ", ".join(f"{r} {values['preference'][r][j, 0]:.3f}..{values['preference'][r][j, -1]:.3f}"
                              for r in robots_used), file=sys.stderr, flush=True)
    seconds["total"] = time.perf_counter() - began

    def summary(table):
        stats = [interval(table[:, e]) for e in range(len(eps))]
        return {"mean": [s[0] for s in stats], "ci95": [list(s[1]) for s in stats], "values": table.tolist()}

    results = {m: {r: {**summary(values[m][r]), "error": errors[m][r].tolist()} for r in robots_used} for m in MEASURES}
    differences = {m: {f"{a} - {b}": summary(values[m][a] - values[m][b]) for a, b in DIFFERENCES
                       if a in robots_used and b in robots_used} for m in MEASURES}
    return {
        "eps": eps.tolist(),
        "robots": list(robots_used),
        "measures": list(MEASURES),
        "results": results,
        "differences": differences,
        "participants": {"type": [TYPES[t] for t in truth_types],
                         "order": truth.order[::int(num_demonstrations)].tolist(),
                         "folds": fold_info},
        "settings": {"num_participants": num_p, "num_folds": num_f, "num_demonstrations": int(num_demonstrations),
                     "deviation": float(deviation), "seed": int(seed), "types_method": types_method,
                     "human_model": human_model, "cross_reward": cross_reward, "cross_r": float(cross_r),
                     "cross_discount": None if cross_discount is None else float(cross_discount),
                     "random_actions": None if random_actions is None else list(random_actions),
                     "evaluation": evaluation, "num_episodes": int(num_episodes) if evaluation != "exact" else 0,
                     "resolution": int(resolution), "irl_l2": float(irl_l2), "irl_features": list(FEATURES),
                     "svi_steps": int(svi_steps) if types_method == "svi" else 0,
                     "svi_draws": int(svi_draws) if types_method == "svi" else 0},
        "seconds": seconds,
    }


def format_table(result: dict, measure: str = "preference") -> str:
    """The study's table for one measure: mean and 95% interval per robot (rows) and eps (columns).

    Example:
      >>> fake = {"eps": [0.0, 0.5], "robots": ["learned"], "settings": {"num_participants": 2},
      ...         "results": {"team": {"learned": {"mean": [-2.85, -2.9], "ci95": [[-2.9, -2.8], [-3.0, -2.8]]}}}}
      >>> print(format_table(fake, "team"))
      team reward (mean over 2 left-out participants, 95% interval)
      robot                               eps=0                   eps=0.5
      learned           -2.850 [-2.900, -2.800]   -2.900 [-3.000, -2.800]
    """
    eps = result["eps"]
    num = result["settings"].get("num_folds", result["settings"]["num_participants"])
    lines = [f"{measure} reward (mean over {num} left-out participants, 95% interval)",
             f"{'robot':<15}" + "".join(f"eps={e:g}".rjust(26) for e in eps)]
    for robot in result["robots"]:
        row = result["results"][measure][robot]
        lines.append(f"{robot:<15}" + "".join(f"{m:.3f} [{lo:.3f}, {hi:.3f}]".rjust(26)
                                              for m, (lo, hi) in zip(row["mean"], row["ci95"])))
    return "\n".join(lines)


__all__ = ["CROSS_REWARDS", "DEFAULT_EPS", "MEASURES", "PLACING", "ROBOTS", "cross_training_policy", "format_table", "interval", "learned_rewards",
           "robustness_study", "tree_value"]
