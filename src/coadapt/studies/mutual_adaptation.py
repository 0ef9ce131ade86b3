"""Study 2 of the BAM paper (Secs. VI-VII): Fixed, Mutual-adaptation and Cross-training robots, simulated.

Simulated people (`coadapt.models.bam`, memory ``k``, noise ``eps``) whose adaptability
is drawn from a population (``alpha_dist``, `coadapt.models.population.sample_alpha`) all
state Goal 2 as their preference (the task's preferred mode), as every counted participant
of the paper did. Each works with each robot (the same people in every condition: common
random numbers, which only sharpens the comparison):

* **Fixed**: always toward Goal 1 (`coadapt.robots.fixed_robot`), two rounds.
* **Mutual-adaptation**: the BAM-MOMDP policy (`coadapt.planning.bam_momdp` with memory
  ``k``, the paper's alpha grid under a uniform prior, the people's ``eps``: the defaults of
  ``coadapt plan``), `coadapt.robots.mutual_robot`, two rounds, its belief over alpha kept
  from the first round to the second.
* **Cross-training** (paper Sec. VI-A; Nikolaidis & Shah 2013, Figs. 1-3), the robot's
  mental model `coadapt.models.mental_model` learned per person: round 1 the **forward
  phase** (the initial policy toward Goal 1, as in the paper), the person's responses
  counted into ``T`` over a uniform prior of ``pre_observation_count`` pseudo-observations
  per state and robot action; round 2 the **rotation phase**: roles switched, the person
  (same BAM policy, fresh history) pushes in the robot's role and the robot, in the person's
  role, samples its action from ``T`` given the person's action (cross-training paper
  Fig. 3, line 4); ``R(s, a) += reward_increment`` for each state and action the person
  showed (Eq. 2); the policy is recomputed by value iteration at discount 0.9; then the
  **task-execution phase** with it, where adaptation is read (the paper: "in the
  task-execution phase of the Cross-training session").

  Table carrying has cycles (4 -> 3 -> 4), which Eq. 2 on its own turns into loops: with
  rewards only for shown actions, going round two shown states forever is worth more than
  finishing (measured: with ``r = 10`` and the task's rewards as the initial ones, every
  execution round hit the step limit). Two choices keep the learned robot finishing, as the
  paper's did: the initial rewards (the task's, expected under the prior ``T``, "from prior
  knowledge about the task") carry a cost ``step_cost`` per step, which one showing of an
  action cancels (``reward_increment = step_cost = 1``), and a push the person repeats in
  the same state while the partner disagrees counts once (`_first_showings`). Then a loop
  away from the goals is worth at most 0 and reaching a goal more (measured: no execution round cut off).

**Read-out** (paper Sec. VII-B): a person adapted when the final round ended at Goal 1.
``goal1_share`` with its Wilson 95% interval over participants; the team's reward (the
final round's discounted return, task discount 0.95) with a percentile-bootstrap interval;
``cut_off``: final-round sessions that hit the step limit before either goal. As a proxy
for the trust result, ``never_adapting`` runs the same conditions with ``never_adapting``
people of alpha = 0 (same ``eps``) and reports how often the robot disagreed with them
(share of steps where the two pushed opposite ways, over all their rounds and over the final
round alone) and how many it let finish at their Goal 2 (with ``never_adapting = 0`` these
figures are ``None``, ``null`` in the JSON).

The step limit (``max_steps``, default 1000) is long because the Fixed robot's partner can
only finish at Goal 1, and a person with alpha near 0 gets there only through noise: with
alpha = 0.003 and eps = 0.05 that took 287 steps (measured). ``cut_off`` says whether it was
long enough; the tests check that it is 0 for the Fixed robot.

Measured (``coadapt study mutual-adaptation``: seed 0, 200 people, alpha uniform, 50 never
adapting; 38 s of which most is compilation, on 2 shared cores): Goal 1 reached by 1.00
[0.98, 1.00] with Fixed, 0.78 [0.72, 0.83] with Mutual-adaptation, 0.36 [0.29, 0.42] with
Cross-training (paper: 1.0, 0.57, 0.26); team reward 5.83, 6.03, 5.06; the never-adapting
people finish at their Goal 2 with 0 %, 94 %, 100 % of them. The uniform population is our
choice (the paper gives none; it is the planner's prior): it is more adaptive than the
paper's people, hence the higher shares. The longest Fixed round took 725 steps.

Letters: P participants, X world states, R robot actions, H human actions, T steps.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError
from coadapt.studies._stats import bootstrap_mean, wilson

PAPER = {"fixed": 1.0, "mutual-adaptation": 0.57, "cross-training": 0.26}
"""BAM paper Sec. VII-B / Fig. 7a: the share who ended at Goal 1 (Fixed: all, as it is the only way)."""

CROSS_TRAINING_DISCOUNT = 0.9  # the cross-training paper's value iteration


def mutual_adaptation_study(participants: int = 200, seed: int = 0, *, alpha_dist: str = "uniform",
                            never_adapting: int = 50, eps: float = 0.05, k: int = 3, max_steps: int = 1000,
                            reward_increment: float = 1.0, step_cost: float = 1.0,
                            pre_observation_count: float = 1.0, momdp=None, solution=None) -> dict:
    """Run Study 2 in simulation and return SPEC 9's ``mutual-adaptation`` object (module docstring).

    Args:
      participants: simulated people drawn from ``alpha_dist``.
      seed: every random draw follows from it.
      alpha_dist: the population of adaptability (``uniform``, ``beta:A,B``, ...).
      never_adapting: extra people with alpha = 0 for the trust proxy (0: no proxy, its figures ``None``).
      eps: the people's noise (and the MOMDP's).
      k: the people's BAM memory (and the MOMDP's).
      max_steps: the step limit of every round.
      reward_increment: cross-training's ``r`` (Eq. 2).
      step_cost: cross-training's prior cost of a step, subtracted from its initial rewards.
      pre_observation_count: cross-training's prior weight on uniform transitions.
      momdp, solution: the Mutual-adaptation robot's plan (a `bam_momdp` of memory ``k`` and
        its `solve`; the demo passes one with its fitted prior); default the paper's MOMDP.

    Returns:
      ``{"robots": {name: {"goal1_share", "ci95", "n", "reward": {"mean", "ci95"}, "cut_off", "longest_round",
      "never_adapting": {"n", "goal2_share", "disagree_share": {"mean", "ci95"},
      "final_round_disagree_share": {"mean", "ci95"}}}}, "paper": PAPER, "settings": {...}}`` with the names ``fixed``, ``mutual-adaptation``, ``cross-training``.
      With ``never_adapting=0`` there is no trust proxy: ``never_adapting`` is ``{"n": 0}``
      with every figure ``None`` (``null`` in JSON; the object stays valid JSON, without NaN).

    Raises:
      InputError: a count below 1 (``never_adapting`` below 0), ``eps`` outside [0, 1], an
        unknown ``alpha_dist``.

    Example (the run compiles for ~30 s, so tests/test_study_mutual.py runs it, not the doctest):
      >>> out = mutual_adaptation_study(participants=8, never_adapting=2)  # doctest: +SKIP
      >>> sorted(out["robots"]), out["robots"]["fixed"]["n"], out["paper"]["cross-training"]  # doctest: +SKIP
      (['cross-training', 'fixed', 'mutual-adaptation'], 8, 0.26)
      >>> mutual_adaptation_study(participants=0)
      Traceback (most recent call last):
      ...
      coadapt.errors.InputError: mutual_adaptation_study: participants must be an integer >= 1, got 0
    """
    from coadapt.models import bam
    from coadapt.models.population import sample_alpha
    from coadapt.tasks import table_carrying

    _check(participants, never_adapting, eps, k, max_steps, reward_increment + step_cost, pre_observation_count)
    task = table_carrying(max_steps=int(max_steps))
    keys = jax.random.split(jax.random.PRNGKey(int(seed)), 8)
    try:
        alpha = np.asarray(sample_alpha(alpha_dist, int(participants), keys[0]), np.float32)
    except ValueError as e:
        raise InputError(f"mutual_adaptation_study: {e}") from None
    alpha = np.concatenate([alpha, np.zeros(int(never_adapting), np.float32)])
    people = bam.Params.create(alpha, eps=float(eps), preferred_mode=task.preferred_mode)
    human = bam.human_policy(task, k=int(k))
    runs = {
        "fixed": _fixed(task, human, people, keys[1:3]),
        "mutual-adaptation": _mutual(task, human, people, keys[3], k=int(k), eps=float(eps), momdp=momdp,
                                     solution=solution),
        "cross-training": _cross_training(task, human, people, keys[4:7], reward_increment=float(reward_increment),
                                          pre_observation_count=float(pre_observation_count), step_cost=float(step_cost)),
    }
    n = int(participants)
    robots = {name: _summary(task, run, n, seed=int(seed) + i) for i, (name, run) in enumerate(runs.items())}
    return {"robots": robots, "paper": dict(PAPER),
            "settings": {"alpha_dist": alpha_dist, "eps": float(eps), "k": int(k), "max_steps": int(max_steps),
                         "never_adapting": int(never_adapting), "reward_increment": float(reward_increment),
                         "step_cost": float(step_cost),
                         "pre_observation_count": float(pre_observation_count),
                         "ci95": "goal1_share and goal2_share: Wilson score; means: percentile bootstrap over participants"}}


# ------------------------------------------------------------------ the three conditions
# Each returns a list of rounds, each a dict of numpy arrays over people:
# final [P], ret [P], robot [P, T], human [P, T], mask [P, T].


def _round(roll, s: int = 0) -> dict:
    return {"final": np.asarray(roll.final_state[:, s]), "ret": np.asarray(roll.discounted_return[:, s]),
            "robot": np.asarray(roll.robot_action[:, s]), "human": np.asarray(roll.human_action[:, s]),
            "mask": np.asarray(roll.mask[:, s])}


def _fixed(task, human, people, keys) -> list:
    from coadapt.robots import fixed_robot
    from coadapt.tasks import simulate

    # The Fixed robot is stateless and BAM's history restarts each round, so two one-round
    # runs are two rounds; they share the compiled one-round program of cross-training.
    return [_round(simulate(task, fixed_robot(task), human, people, key, 1, task.max_steps)[1]) for key in keys]


def _mutual(task, human, people, key, *, k: int, eps: float, momdp=None, solution=None) -> list:
    from coadapt.models.bam import DEFAULT_ALPHA_GRID
    from coadapt.planning import bam_momdp, solve
    from coadapt.robots import mutual_robot
    from coadapt.tasks import simulate

    if momdp is None:
        momdp = bam_momdp(task, k=k, alpha_grid=DEFAULT_ALPHA_GRID, eps=eps)
    if solution is None:
        solution = solve(momdp, progress=False)
    robot = mutual_robot(task, solution=solution, momdp=momdp, carry_belief=True)
    _, roll = simulate(task, robot, human, people, key, 2, task.max_steps)
    return [_round(roll, 0), _round(roll, 1)]


def _cross_training(task, human, people, keys, *, reward_increment: float, pre_observation_count: float,
                    step_cost: float) -> list:
    from coadapt.logs import sessions_from_arrays
    from coadapt.models import mental_model as mm
    from coadapt.robots import cross_training_robot, fixed_robot
    from coadapt.tasks import decisions, simulate

    d = decisions(task)
    _, roll = simulate(task, fixed_robot(task), human, people, keys[0], 1, task.max_steps)  # forward phase
    forward = _round(roll)
    num_p = forward["final"].shape[0]
    models = []
    for p in range(num_p):
        one = sessions_from_arrays(np.asarray(roll.state[p]), forward["robot"][p:p + 1], forward["human"][p:p + 1],
                                   forward["mask"][p:p + 1], [0], task)
        prior = mm.initial_model(d, pre_observation_count=pre_observation_count, initial_reward="task")
        prior = prior._replace(reward=prior.reward - step_cost)
        models.append(mm.forward_update(prior, d, one))
    responses = jnp.asarray(np.stack([mm.next_action_probs(m) for m in models]), jnp.float32)  # [P, X, R, H]
    rotation = _rotation_phase(task, human, people, responses, keys[1])
    policies = []
    for p, model in enumerate(models):
        # the person showed the robot's role: their actions are the robot actions of the log
        shown = sessions_from_arrays(rotation["state"][p:p + 1], rotation["human"][p:p + 1], rotation["robot"][p:p + 1],
                                     _first_showings(rotation["state"][p], rotation["human"][p], rotation["mask"][p])[None],
                                     [0], task)
        model = mm.rotation_update(model, d, shown, r=reward_increment)
        policies.append(np.asarray(mm.solve(model, d, discount=CROSS_TRAINING_DISCOUNT)[1]))
    execution = _play_policies(task, human, people, np.stack(policies), d, keys[2])
    return [forward, rotation, execution]


def _first_showings(state, action, mask) -> np.ndarray:
    """bool ``[T]``: the first step showing each (state, action); a push repeated while the partner disagreed is not a new one.

    Repeats that add up make a two-state cycle outweigh finishing (the rewarded-cycle
    problem of `coadapt.models.mental_model.initial_model`), and the table loops forever.
    """
    seen = set()
    first = np.zeros_like(mask)
    for t in np.flatnonzero(mask):
        pair = (int(state[t]), int(action[t]))
        first[t] = pair not in seen
        seen.add(pair)
    return first


def _rotation_phase(task, human, people, responses, key) -> dict:
    """Roles switched: the person pushes in the robot's role, the robot answers by its model ``T``.

    Table carrying is symmetric (the same actions and modes for both roles), so the person's
    BAM policy applies unchanged with the two roles' actions swapped.
    """
    if tuple(task.robot_actions) != tuple(task.human_actions) or not np.array_equal(task.robot_action_mode,
                                                                                   task.human_action_mode):
        raise InputError(f"the rotation phase swaps roles: task {task.name} must give both the same actions and modes")
    arrays = (jnp.asarray(task.next_state), jnp.asarray(task.terminal), jnp.int32(task.start_state))
    (state, robot, person, mask), final = _rotation_rollout(arrays, human, people, responses, key,
                                                            max_steps=task.max_steps)
    # "robot" is the robot in the person's role, "human" the person in the robot's role
    return {"state": np.asarray(state), "robot": np.asarray(robot), "human": np.asarray(person), "mask": np.asarray(mask),
            "final": np.asarray(final), "ret": np.zeros(state.shape[0])}


@partial(jax.jit, static_argnames=("max_steps",))
def _rotation_rollout(arrays, human, people, responses, key, max_steps: int):
    next_state, terminal, start = arrays

    def one(params, probs_xrh, key):
        def step(carry, key):
            x, done, h_state = carry
            k_p, k_r = jax.random.split(key)
            a_p = jax.random.categorical(k_p, jnp.log(human.probs(params, h_state, x)))
            a_r = jax.random.categorical(k_r, jnp.log(probs_xrh[x, a_p]))
            live = ~done
            x_next = jnp.where(live, next_state[x, a_p, a_r], x)
            h_new = human.update(params, h_state, x, a_r, a_p)  # the person's partner is the robot
            h_state = jax.tree_util.tree_map(lambda n, o: jnp.where(live, n, o), h_new, h_state)
            return (x_next, done | terminal[x_next], h_state), (x, a_r, a_p, live)

        carry0 = (start, terminal[start], human.init(params))
        (x_end, _, _), out = jax.lax.scan(step, carry0, jax.random.split(key, max_steps))
        return out, x_end

    num_p = responses.shape[0]
    return jax.vmap(one)(people, responses, jax.random.split(key, num_p))


def _play_policies(task, human, people, policies, d, key) -> dict:
    """Each person's task-execution round with their own cross-training policy ``policies[p]`` (int ``[P, X]``).

    People share few distinct policies: each distinct one plays against everyone with the same
    key (one compiled program, common random numbers) and each person keeps their own policy's run.
    """
    from coadapt.robots import cross_training_robot
    from coadapt.tasks import simulate

    distinct, which = np.unique(policies, axis=0, return_inverse=True)
    which = np.asarray(which).reshape(-1)
    out = None
    for j, policy in enumerate(distinct):
        _, roll = simulate(task, cross_training_robot(policy.astype(np.int32), d, task), human, people, key, 1,
                           task.max_steps)
        run = _round(roll)
        if out is None:
            out = {name: np.zeros_like(v) for name, v in run.items()}
        mine = which == j
        for name, v in run.items():
            out[name][mine] = v[mine]
    return out


# ------------------------------------------------------------------ read-out


def _summary(task, rounds: list, n: int, seed: int) -> dict:
    goal1, goal2 = task.goal_state("goal1"), task.goal_state("goal2")
    last = rounds[-1]
    reached = last["final"][:n] == goal1
    ended = (last["final"][:n] == goal1) | (last["final"][:n] == goal2)
    steps = sum(r["mask"].sum(axis=1) for r in rounds)
    disagree = sum(((r["robot"] != r["human"]) & r["mask"]).sum(axis=1) for r in rounds)
    share = disagree[n:] / np.maximum(steps[n:], 1)
    final = (((last["robot"] != last["human"]) & last["mask"]).sum(axis=1) / np.maximum(last["mask"].sum(axis=1), 1))[n:]
    z = len(share)
    if z:
        trust = {"n": z, "goal2_share": float(np.mean(last["final"][n:] == goal2)),
                 "disagree_share": {"mean": float(share.mean()), "ci95": bootstrap_mean(share, seed)},
                 "final_round_disagree_share": {"mean": float(final.mean()), "ci95": bootstrap_mean(final, seed)}}
    else:  # no never-adapting people: no trust proxy (null in JSON, not NaN, which JSON has no word for)
        trust = {"n": 0, "goal2_share": None, "disagree_share": {"mean": None, "ci95": None},
                 "final_round_disagree_share": {"mean": None, "ci95": None}}
    return {
        "goal1_share": float(reached.mean()), "ci95": wilson(int(reached.sum()), n), "n": n,
        "reward": {"mean": float(last["ret"][:n].mean()), "ci95": bootstrap_mean(last["ret"][:n], seed)},
        "cut_off": int((~ended).sum()),
        "longest_round": int(max(r["mask"].sum(axis=1).max() for r in rounds)),
        "never_adapting": trust,
    }


def _check(participants, never_adapting, eps, k, max_steps, reward_increment, pre_observation_count) -> None:
    for name, value, low in (("participants", participants, 1), ("never_adapting", never_adapting, 0), ("k", k, 1),
                             ("max_steps", max_steps, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InputError(f"mutual_adaptation_study: {name} must be an integer >= {low}, got {value!r}")
    if not 0.0 <= float(eps) <= 1.0:
        raise InputError(f"mutual_adaptation_study: eps must lie in [0, 1], got {eps}")
    if not np.isfinite(float(reward_increment)) or float(pre_observation_count) < 0:
        raise InputError(f"mutual_adaptation_study: reward_increment must be finite and pre_observation_count >= 0, "
                         f"got {reward_increment} and {pre_observation_count}")
