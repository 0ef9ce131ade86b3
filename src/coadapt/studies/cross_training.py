"""Study 1 of the cross-training paper (Nikolaidis & Shah, HRI 2013, Secs. IV-V) with simulated trainers.

Between subjects on place-and-drill: one group of simulated people (`coadapt.studies.trainers`)
cross-trains with the robot, another trains it by assigning rewards (Sarsa(lambda),
`coadapt.robots.reward_assignment`). Both robots start from the same prior knowledge, chosen
"clearly different from the participant's preference" (paper Sec. IV-C): the rewards of an
expert for the *other* type (`coadapt.tasks.expert_rewards`: an efficient person's robot
starts by waiting until all screws are placed, a safe person's by drilling at once), and
transitions ``T0``: uniform over the human's valid next actions (the paper's "we assume a
uniform prior"), weighted by a pre-observation count (docs/cross_training.md).

* **Cross-training**, per round: a forward phase (the robot plays its policy, the person
  places; `mental_model.forward_update` counts the branches), a rotation phase (the person
  drills as they prefer while the robot places as its model predicts, sampled from ``T``;
  `mental_model.rotation_update` adds ``r`` to ``R(z, a)`` for each action shown), then the
  policy is recomputed by the jitted value iteration (`mental_model.solve`, discount 0.9).
* **Reward assignment**, per round: ``episodes_per_round`` episodes in which the robot acts
  greedily on ``Q`` (initially ``initial_value`` on the prior model's policy, 0 elsewhere: the
  same initial policy, which one ``-r`` can overturn), the person
  places and assigns ``{-r, 0, +r}`` after each robot action, and Sarsa(lambda) learns
  (lambda = gamma = 0.9, alpha = 0.3). ``T`` is counted from the same episodes, as the paper
  does to compute its entropy rate.

After each round: the **mental-model similarity** (`mental_model.similarity`, the share of
the person's annotated robot actions the policy takes) and the **entropy rate** of the
chain the model induces under the person's preferred robot actions, over the states of
their annotated sequence (`mental_model.entropy_rate`, Eq. 1). After training, a task
execution: the learned policy plays one episode with the person (robot idle steps, human
idle steps, concurrent steps: the human places while the robot drills).

`strategy_change` reruns the cross-training group with every person changing their order
of holes after convergence: the entropy rate, computed with their first preference as the
thesis does, rises in the round of the change (thesis Sec. 4.4.1).
"""

from __future__ import annotations

import jax
import numpy as np

from coadapt.errors import InputError
from coadapt.logs import sessions_from_arrays, take_participants
from coadapt.models import mental_model
from coadapt.robots.reward_assignment import SarsaParams, Teacher, greedy, initial_state, play_episodes
from coadapt.studies import trainers as tr
from coadapt.studies._stats import bootstrap_mean
from coadapt.tasks import decisions as task_decisions
from coadapt.tasks import expert_rewards, get_task
from coadapt.tasks.drill import WAIT

PAPER = {"cross-training": 0.96, "reward-assignment": 0.75}
CONDITIONS = ("cross-training", "reward-assignment")


def _sessions(task, decisions, episodes, p: int):
    """One trainer's played episode as `Sessions` (the opening dropped: it is the log's first decision step)."""
    z = np.asarray(episodes.z[p : p + 1, 1:])
    mask = np.asarray(episodes.mask[p : p + 1, 1:])
    x = np.where(mask, np.asarray(decisions.state)[z], 0)
    h = np.where(mask, np.asarray(decisions.human)[z], 0)
    a = np.where(mask, np.asarray(episodes.robot[p : p + 1, 1:]), 0)
    width = max(1, int(mask.sum()))
    return sessions_from_arrays(x[:, :width], a[:, :width], h[:, :width], mask[:, :width], [0], task)


def _task_metrics(decisions, episodes) -> dict:
    """Robot idle, human idle and concurrent steps of task-execution episodes: int ``[P]`` each."""
    z, a, mask = np.asarray(episodes.z), np.asarray(episodes.robot), np.asarray(episodes.mask)
    steps = mask & (np.asarray(decisions.state)[z] >= 0)
    human = np.asarray(decisions.human)[z]
    return {"robot_idle_steps": (steps & (a == WAIT)).sum(axis=1),
            "human_idle_steps": (steps & (human == WAIT)).sum(axis=1),
            "concurrent_steps": (steps & (a != WAIT) & (human != WAIT)).sum(axis=1)}


def _onehot(policy, num_r: int) -> np.ndarray:
    return (np.asarray(policy)[..., None] == np.arange(num_r)).astype(np.float32)


def train(trainers: tr.Trainer, condition: str, key, *, rounds: int = 3, r: float = 5.0,
          pre_observation_count: float = 1.0, episodes_per_round: int = 1, initial_value: float = 1.0,
          params: SarsaParams = SarsaParams(),
          discount: float = 0.9, max_steps: int = 20) -> dict:
    """Train one robot per trainer in one condition and measure it after each round (module docstring).

    Args:
      trainers: `trainers.Trainer`, ``P`` people.
      condition: ``"cross-training"`` or ``"reward-assignment"``.
      key: PRNG key.
      rounds: training rounds.
      r: the rotation phase's reward increment and the size of the assigned rewards.
      pre_observation_count: the Dirichlet prior's weight on ``T0``.
      episodes_per_round: Sarsa(lambda) episodes per round.
      initial_value: Sarsa's initial ``Q``: this on the prior model's policy, 0 elsewhere.
      params: `SarsaParams`.
      discount: value iteration's discount (the paper's 0.9).
      max_steps: the step limit of an episode.

    Returns:
      dict of arrays: ``similarity`` and ``entropy_rate`` float ``[P, rounds]``, ``entropy_rate_initial``
      ``[P]``, ``policy`` int ``[P, Z]`` (the final one), and the task metrics int ``[P]``.

    Example:
      >>> t = tr.make_trainers([0, 1], [[0, 1, 2], [2, 1, 0]])
      >>> out = train(t, "cross-training", jax.random.PRNGKey(0), rounds=2)
      >>> out["similarity"].shape, bool((out["entropy_rate"][:, -1] < out["entropy_rate_initial"]).all())
      ((2, 2), True)
    """
    if condition not in CONDITIONS:
        raise InputError(f"train: condition {condition!r}: expected one of {', '.join(CONDITIONS)}")
    if int(rounds) < 1 or int(episodes_per_round) < 1 or not float(r) > 0:
        raise InputError(f"train: rounds and episodes_per_round >= 1 and r > 0 expected, got {rounds}, "
                         f"{episodes_per_round}, {r}")
    task = get_task("place-and-drill")
    d = task_decisions(task)
    num_p, num_z, num_r = len(trainers.kind), d.num_states, np.shape(d.robot_valid)[1]
    expert = expert_rewards(d)
    models = [mental_model.initial_model(d, None, pre_observation_count, expert[1 - k]) for k in trainers.kind]
    solved = [mental_model.solve(m, d, discount=discount) for m in models]
    policy = np.stack([np.asarray(s[1], np.int64) for s in solved])
    learner = initial_state(initial_value * _onehot(policy, num_r))
    notes = tr.annotations(task, d, trainers.kind, trainers.order)  # the first preference, as annotated
    keep = tr.sequence_states(d, notes)
    _, preferred = tr.preferences(d, trainers.kind, trainers.order)
    entropy0 = np.array([mental_model.entropy_rate(m, d, preferred[p], keep[p]) for p, m in enumerate(models)])
    sim, ent = np.zeros((num_p, rounds)), np.zeros((num_p, rounds))
    neutral_feedback = np.zeros((num_p, num_z, num_r, 3))
    for k in range(rounds):
        kind, order = tr.strategy(trainers, k)
        placing, robot_pref = tr.preferences(d, kind, order)
        people = Teacher(tr.human_probs(d, placing, trainers.slip),
                         tr.feedback_probs(d, robot_pref, trainers.neutral, trainers.future))
        if condition == "cross-training":
            key, k_fwd, k_rot = jax.random.split(key, 3)
            _, fwd = play_episodes(d, initial_state(_onehot(policy, num_r)), people, k_fwd, learn=False, max_steps=max_steps)
            models = [mental_model.forward_update(m, d, _sessions(task, d, fwd, p)) for p, m in enumerate(models)]
            robot_side = Teacher(np.stack([mental_model.next_action_probs(m) for m in models]), neutral_feedback)
            _, rot = play_episodes(d, initial_state(_onehot(robot_pref, num_r)), robot_side, k_rot, learn=False,
                                   max_steps=max_steps)
            models = [mental_model.rotation_update(m, d, _sessions(task, d, rot, p), r) for p, m in enumerate(models)]
            policy = np.stack([np.asarray(mental_model.solve(m, d, discount=discount)[1], np.int64) for m in models])
        else:
            for _ in range(int(episodes_per_round)):
                key, k_ep = jax.random.split(key)
                learner, ep = play_episodes(d, learner, people, k_ep, r=r, params=params, learn=True, max_steps=max_steps)
                models = [mental_model.forward_update(m, d, _sessions(task, d, ep, p)) for p, m in enumerate(models)]
            policy = np.asarray(greedy(learner.q, d.robot_valid), np.int64)
        sim[:, k] = [mental_model.similarity(d, policy[p], take_participants(notes, [p]))[0] for p in range(num_p)]
        ent[:, k] = [mental_model.entropy_rate(m, d, preferred[p], keep[p]) for p, m in enumerate(models)]
    kind, order = tr.strategy(trainers, rounds)
    placing, _ = tr.preferences(d, kind, order)
    key, k_exec = jax.random.split(key)
    people = Teacher(tr.human_probs(d, placing, trainers.slip), neutral_feedback)
    _, execution = play_episodes(d, initial_state(_onehot(policy, num_r)), people, k_exec, learn=False, max_steps=max_steps)
    return {"similarity": sim, "entropy_rate": ent, "entropy_rate_initial": entropy0, "policy": policy,
            **_task_metrics(d, execution)}



def _summary(values, seed: int = 0) -> dict:
    """Mean and its percentile-bootstrap 95% interval over the simulated people (it stays inside [0, 1] for shares)."""
    v = np.asarray(values, np.float64)
    return {"mean": float(v.mean()), "ci95": bootstrap_mean(v, seed), "n": int(v.size)}


def strategy_change(participants: int = 12, seed: int = 0, rounds: int = 5, change_round: int = 3, **options) -> dict:
    """The entropy rate when people change their order of holes after convergence (thesis Sec. 4.4.1), cross-training.

    The same trainers twice, with the same random numbers: consistent, and changing to
    another order from round ``change_round`` (0-based) on. The entropy rate is computed
    with their first preference (the thesis's annotated one).

    Returns:
      ``{"consistent": [per round], "changed": [per round], "change_round": k, "rise": {"mean", "ci95", "n"}}``,
      with ``rise`` the changed people's entropy rate in round ``k`` minus round ``k - 1``.

    Example:
      >>> out = strategy_change(participants=2, rounds=3, change_round=2)
      >>> out["rise"]["mean"] > 0
      True
    """
    if not 1 <= int(change_round) < int(rounds):
        raise InputError(f"strategy_change: change_round must lie in [1, rounds), got {change_round} with {rounds} rounds")
    key_train = jax.random.fold_in(jax.random.PRNGKey(int(seed)), 2)
    changing = tr.draw_trainers(np.random.default_rng([int(seed), 1]), int(participants), change_round=int(change_round))
    consistent = changing._replace(change_round=np.full_like(changing.change_round, -1))
    a = train(consistent, "cross-training", key_train, rounds=rounds, **options)["entropy_rate"]
    b = train(changing, "cross-training", key_train, rounds=rounds, **options)["entropy_rate"]
    return {"consistent": a.mean(axis=0).tolist(), "changed": b.mean(axis=0).tolist(), "change_round": int(change_round),
            "rise": _summary(b[:, change_round] - b[:, change_round - 1])}


def cross_training_study(participants: int = 18, seed: int = 0, rounds: int = 3, *, neutral: float = 0.2,
                         future: float = 0.2, slip: float = 0.0, r: float = 5.0, pre_observation_count: float = 1.0,
                         episodes_per_round: int = 2, change: bool = True) -> dict:
    """Cross-training vs reward assignment (SPEC section 9's ``cross-training`` JSON), plus task metrics.

    Args:
      participants: simulated people per condition (the paper: 36 in two groups).
      seed: the seed of the people and their training.
      rounds: training rounds.
      neutral, future: the reward-assignment failure modes' per-step probabilities
        (`coadapt.studies.trainers`); they apply to the Sarsa group only (the other never
        assigns rewards).
      slip: the people's per-step probability of placing another hole.
      r: the reward increment and magnitude.
      pre_observation_count: the transition prior's weight.
      episodes_per_round: Sarsa(lambda) episodes per round (cross-training plays two per
        round, forward and rotation).
      change: add ``strategy_change`` (`strategy_change`: as many people, 5 rounds, the change in round 4).

    Returns:
      ``{"similarity": {condition: {"mean", "ci95", "n"}}, "entropy_rate": {condition: [per round]},
      "paper": {...}}`` and the extra keys ``similarity_per_round`` (with its ``similarity_per_round_ci95``), ``entropy_rate_ci95``,
      ``entropy_rate_initial``, ``entropy_rate_decrease`` (percent of the initial value, the
      paper's Fig. 7), ``task`` (per condition: robot idle, human idle and concurrent steps
      of the task execution, all people and the efficient ones, the paper's subset),
      ``strategy_change`` and ``settings``.

    Example:
      >>> out = cross_training_study(participants=2, rounds=2, change=False)
      >>> sorted(out)[:4], len(out["entropy_rate"]["cross-training"])
      (['entropy_rate', 'entropy_rate_ci95', 'entropy_rate_decrease', 'entropy_rate_initial'], 2)
    """
    if int(participants) < 2:
        raise InputError(f"cross_training_study: participants must be at least 2 per condition, got {participants}")
    options = dict(rounds=int(rounds), r=float(r), pre_observation_count=float(pre_observation_count))
    rng = np.random.default_rng([int(seed), 0])
    groups = {"cross-training": tr.draw_trainers(rng, int(participants), slip=slip),
              "reward-assignment": tr.draw_trainers(rng, int(participants), neutral=neutral, future=future, slip=slip)}
    out = {"similarity": {}, "entropy_rate": {}, "paper": dict(PAPER), "similarity_per_round": {},
           "similarity_per_round_ci95": {}, "entropy_rate_ci95": {}, "entropy_rate_initial": {}, "entropy_rate_decrease": {}, "task": {}}
    for i, (name, people) in enumerate(groups.items()):
        res = train(people, name, jax.random.fold_in(jax.random.PRNGKey(int(seed)), i), episodes_per_round=int(episodes_per_round), **options)
        out["similarity"][name] = _summary(res["similarity"][:, -1], int(seed))
        out["similarity_per_round"][name] = res["similarity"].mean(axis=0).tolist()
        out["similarity_per_round_ci95"][name] = [_summary(v, int(seed))["ci95"] for v in res["similarity"].T]
        out["entropy_rate"][name] = res["entropy_rate"].mean(axis=0).tolist()
        out["entropy_rate_ci95"][name] = [_summary(v)["ci95"] for v in res["entropy_rate"].T]
        out["entropy_rate_initial"][name] = float(res["entropy_rate_initial"].mean())
        decrease = 100.0 * (1.0 - res["entropy_rate"] / res["entropy_rate_initial"][:, None])
        out["entropy_rate_decrease"][name] = decrease.mean(axis=0).tolist()
        efficient = people.kind == 0
        out["task"][name] = {m: {"all": _summary(res[m]), "efficient": _summary(res[m][efficient]) if efficient.sum() > 1 else None}
                             for m in ("robot_idle_steps", "human_idle_steps", "concurrent_steps")}
    if change:
        out["strategy_change"] = strategy_change(participants=int(participants), seed=int(seed), **options | {"rounds": 5})
    out["settings"] = {"participants": int(participants), "seed": int(seed), "rounds": int(rounds), "neutral": neutral,
                       "future": future, "slip": slip, "r": r, "pre_observation_count": pre_observation_count,
                       "episodes_per_round": int(episodes_per_round), "sarsa": SarsaParams()._asdict(), "discount": 0.9}
    return out
