"""The habit/optimal blend in the shared fit pipeline, registered as ``"habit"`` (SPEC sections 5, 8).

``coadapt fit habit LOGS --task recipe --out POST.nc`` (or
`coadapt.inference.fit(sessions, task, model="habit")`) fits ``eta`` per participant on their
``joint`` sessions, each person's habit ``pi_d`` counted from their ``solo`` sessions, with a
hierarchical Beta population and ``eps`` shared and inferred (the defaults). The hooks:

* ``complete``: ``eta_i`` drawn from its exact conditional given each population draw
  (Rao-Blackwellised, as BAM's ``alpha_i``);
* ``log_likelihood``: each participant's joint steps given a population draw, ``eta_i``
  integrated out (the registry's contract);
* ``step_log_likelihood``: every joint step at each draw's ``eta_i``;
* ``check``: with ``eps`` fixed at 0 an action that is neither habitual nor optimal is
  impossible for every ``eta``: an error naming the session and step.

Letters: D draws, P participants, U rows, N joint steps, Q nodes, X states, H human actions.
"""

from __future__ import annotations

import warnings
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from coadapt.errors import ImpossibleObservation, InputError
from coadapt.models import habit, habit_model as hm
from coadapt.models.quadrature import Nodes, beta_log_weights, beta_params, chunked_draws, quadrature_nodes
from coadapt.models.registry import HumanModel, Option, step_labels


class HabitData(NamedTuple):
    """Everything the blend's model and hooks need, computed once from the logs.

    Attributes:
      rows: `habit_model.Rows` of the joint steps.
      step_row: int ``[N]`` each joint step's row.
      step_session, step_t: int ``[N]`` where each joint step is in the logs.
      habit: float32 ``[P, X, H]`` every participant's habit (from their solo sessions).
      q_h: float32 ``[X, H]`` the optimal model's ``max_r Q``.
      nodes: quadrature nodes.
      num_participants: P (static).
    """

    rows: hm.Rows
    step_row: np.ndarray
    step_session: np.ndarray
    step_t: np.ndarray
    habit: np.ndarray
    q_h: np.ndarray
    nodes: Nodes
    num_participants: int


def _parse_optional(text: str):
    return None if text.lower() in ("none", "infer") else float(text)


def _unit(v):
    return None if v is None or 0.0 <= float(v) <= 1.0 else "must lie in [0, 1]"


def _positive(v):
    return None if v is None or float(v) > 0 else "must be positive"


OPTIONS = (
    Option("eta_prior", "hierarchical", "prior on each eta_i: a Beta population, or independent uniforms",
           choices=hm.ETA_PRIORS),
    Option("rationality", "eps", "the optimal model: eps-optimal (SPEC 8) or Boltzmann-rational with inverse "
           "temperature beta", choices=habit.RATIONALITY),
    Option("eps", None, "fix eps of the eps-optimal model (default: inferred, Beta(1, 19) prior)", parse=_parse_optional,
           check=_unit),
    Option("beta", None, "fix beta of the Boltzmann model (default: inferred, LogNormal(0, 1) prior)",
           parse=_parse_optional, check=_positive),
    Option("num_nodes", 128, "quadrature nodes for the integrals over eta_i", parse=int,
           check=lambda v: None if v >= 8 else "at least 8 nodes"),
    Option("collapse", True, "score unique rows with eta_i integrated out; False: the per-step reference model with "
           "explicit eta_i", cli=False),
)


def _joint_steps(sessions):
    cond = np.asarray(sessions.condition).astype(str)
    mask = np.asarray(sessions.mask, bool) & (cond == habit.JOINT)[:, None]
    return np.nonzero(mask)


def features(sessions, task, *, rationality="eps", eps=None, beta=None, num_nodes=128, **_) -> HabitData:
    """`HabitData`: habits from the ``solo`` sessions, unique rows of the ``joint`` ones.

    Raises:
      coadapt.errors.InputError: no ``joint`` session, or an option of the other rationality.
    """
    if rationality == "eps" and beta is not None:
        raise InputError("habit: beta is the Boltzmann model's parameter; use it with rationality='boltzmann'")
    if rationality == "boltzmann" and eps is not None:
        raise InputError("habit: eps is the eps-optimal model's parameter; use beta with rationality='boltzmann'")
    s_idx, t_idx = _joint_steps(sessions)
    if not len(s_idx):
        conditions = sorted(set(np.asarray(sessions.condition).astype(str)))
        raise InputError(f"habit: no joint session to fit eta on (conditions in the logs: {conditions}); the habit "
                         f"model needs a 'condition' column with '{habit.SOLO}' sessions (the person alone) and "
                         f"'{habit.JOINT}' ones (with a robot)")
    solo = habit.habit_counts(sessions, task, habit.SOLO)
    none = np.flatnonzero(solo.sum(axis=(1, 2)) == 0)
    if len(none):
        ids = np.asarray(sessions.participant_ids)[none]
        warnings.warn(f"habit: {len(none)} participant(s) have no solo session ({', '.join(map(str, ids[:5]))}"
                      f"{', ...' if len(none) > 5 else ''}): their habit is uniform over the valid actions everywhere",
                      UserWarning, stacklevel=3)
    tables = habit.habit_probs(solo, habit.human_valid(task))
    opt = habit.optimal(task)
    participant = np.asarray(sessions.participant)[s_idx]
    state = np.asarray(sessions.state)[s_idx, t_idx]
    action = np.asarray(sessions.human_action)[s_idx, t_idx]
    rows, step_row = hm.rows_from_steps(participant, state, action, tables, opt)
    return HabitData(rows, step_row, s_idx.astype(np.int64), t_idx.astype(np.int64), tables, np.asarray(opt.q_h),
                     quadrature_nodes(int(num_nodes)), int(sessions.num_participants))


def numpyro_model(data: HabitData, *, eta_prior="hierarchical", rationality="eps", eps=None, beta=None, collapse=True, **_):
    """The sampled model: `habit_model.habit_rows` (collapsed) or `habit_model.habit_steps` (reference)."""
    if collapse:
        hm.habit_rows(data.rows, num_participants=data.num_participants, nodes=data.nodes, eta_prior=eta_prior,
                      rationality=rationality, eps=eps, beta=beta)
    else:
        hm.habit_steps(data.rows, data.step_row, num_participants=data.num_participants, eta_prior=eta_prior,
                       rationality=rationality, eps=eps, beta=beta)


def sampler_data(data: HabitData, *, collapse=True, **_) -> HabitData:
    """What the collapsed model reads: the rows and nodes (not the per-step indices and the
    ``[P, X, H]`` habits, which every NUTS chunk would otherwise take as arguments)."""
    if not collapse:
        return data
    return data._replace(step_row=None, step_session=None, step_t=None, habit=None, q_h=None)


def _theta(draws, rationality, eps, beta, num):
    name, fixed = ("eps", eps) if rationality == "eps" else ("beta", beta)
    return draws[name] if fixed is None else jnp.full((num,), float(fixed), jnp.float32)


def _hyper(draws, eta_prior, num):
    if eta_prior == "hierarchical":
        return beta_params(draws["eta_mean"], draws["eta_concentration"])
    return jnp.ones(num, jnp.float32), jnp.ones(num, jnp.float32)



def complete(key, data: HabitData, draws: dict, num_draws: int, *, eta_prior="hierarchical", rationality="eps", eps=None,
             beta=None, **_) -> dict:
    """Add each participant's ``eta`` (exact conditional draws when it was integrated out)."""
    out = dict(draws)
    if "eta" in draws:
        return out
    a, b = _hyper(draws, eta_prior, num_draws)
    theta = _theta(draws, rationality, eps, beta, num_draws)
    out["eta"] = _eta_draws(key, data.rows, data.nodes, a, b, theta, rationality=rationality,
                            num_participants=data.num_participants)
    return out


@partial(jax.jit, static_argnames=("rationality", "num_participants"))
def _eta_draws(key, rows, nodes, a, b, theta, rationality, num_participants):
    def ll(t):
        return hm.node_log_lik(rows, hm.row_optimal(rows, rationality, eps=t, beta=t), nodes.alpha, num_participants)

    return chunked_draws(key, ll, theta, a, b, jnp.arange(num_participants), nodes)


def log_likelihood(data: HabitData, draws: dict, *, eta_prior="hierarchical", rationality="eps", eps=None, beta=None, **_):
    """``[D, P]`` log p(participant i's joint steps | population draw), ``eta_i`` integrated out."""
    num = draws["eta"].shape[0]
    a, b = _hyper(draws, eta_prior, num)
    return _participant_log_lik(data.rows, data.nodes, a, b, _theta(draws, rationality, eps, beta, num),
                                rationality=rationality, num_participants=data.num_participants)


@partial(jax.jit, static_argnames=("rationality", "num_participants"))
def _participant_log_lik(rows, nodes, a, b, theta, rationality, num_participants):
    def one(args):
        a_d, b_d, t = args
        ll = hm.node_log_lik(rows, hm.row_optimal(rows, rationality, eps=t, beta=t), nodes.alpha, num_participants)
        return logsumexp(ll + beta_log_weights(nodes, a_d, b_d), axis=-1)

    return jax.lax.map(one, (a, b, theta), batch_size=16)


def step_log_likelihood(data: HabitData, draws: dict, *, rationality="eps", eps=None, beta=None, **_):
    """``[D, N]`` log p(a_t | eta_i, theta) of every joint step at each draw."""
    num = draws["eta"].shape[0]
    return _step_log_lik(data.rows, jnp.asarray(data.step_row), draws["eta"], _theta(draws, rationality, eps, beta, num),
                         rationality=rationality)


@partial(jax.jit, static_argnames=("rationality",))
def _step_log_lik(rows, step_row, eta, theta, rationality):
    def one(args):
        eta_d, t = args
        opt = hm.row_optimal(rows, rationality, eps=t, beta=t)[step_row]
        p = habit.action_probs(eta_d[rows.participant[step_row]], rows.habit[step_row], opt)
        return jnp.log(jnp.maximum(p, hm.TINY))

    return jax.lax.map(one, (eta, theta), batch_size=64)


def prior(key, data: HabitData, num_draws: int, *, eta_prior="hierarchical", rationality="eps", eps=None, beta=None,
          **_) -> dict:
    """Draws of every posterior variable from the prior (``eta_i`` by the same exact sampler, given no data)."""
    from numpyro.infer import Predictive

    key_model, key_eta = jax.random.split(key)
    draws = Predictive(hm.habit_rows, num_samples=int(num_draws))(
        key_model, data.rows, num_participants=data.num_participants, nodes=data.nodes, eta_prior=eta_prior,
        rationality=rationality, eps=eps, beta=beta)
    out = {name: v for name, v in draws.items() if name != "habit"}
    a, b = _hyper(out, eta_prior, int(num_draws))
    no_data = hm.Rows(data.rows.participant, jnp.zeros_like(data.rows.count), data.rows.habit, data.rows.action,
                      data.rows.optimal)
    out["eta"] = _eta_draws(key_eta, no_data, data.nodes, a, b, jnp.full((int(num_draws),), 0.5, jnp.float32),
                            rationality=rationality, num_participants=data.num_participants)
    return out


def check(data: HabitData, sessions, *, rationality="eps", eps=None, **_) -> None:
    """Refuse a joint step whose action is impossible for every eta (only with eps fixed at 0)."""
    if rationality != "eps" or eps is None:
        return
    opt = np.asarray(hm.row_optimal(data.rows, "eps", eps=float(eps)))
    possible = (np.asarray(data.rows.habit) > 0) | (opt > 0)
    bad = np.flatnonzero(~possible[data.step_row])
    if len(bad):
        ids = np.asarray(sessions.session_ids)
        where = ", ".join(f"session {ids[data.step_session[i]]} step {data.step_t[i]}" for i in bad[:20])
        raise ImpossibleObservation(
            f"habit with eps = {eps}: the logged human action is neither habitual (never taken there in the person's "
            f"solo sessions) nor optimal, so it has probability zero for every eta, at {where}"
            f"{' and more' if len(bad) > 20 else ''}")


def describe(data: HabitData, sessions, task, *, eta_prior="hierarchical", rationality="eps", eps=None, beta=None,
             num_nodes=128, collapse=True, **_) -> dict:
    """The observed joint actions, where each is, every participant's habit table and the fit's settings."""
    session_ids = np.asarray(sessions.session_ids).astype(str)
    participant_ids = np.asarray(sessions.participant_ids).astype(str)
    step_session = session_ids[data.step_session]
    action = np.asarray(sessions.human_action)[data.step_session, data.step_t]
    return {
        "observed": {"human_action": action.astype(np.int64)},
        "constant": {
            "step_session": step_session,
            "step_participant": participant_ids[np.asarray(sessions.participant)[data.step_session]],
            "step_t": data.step_t.astype(np.int64),
            "habit": np.asarray(data.habit, np.float32),
            "q_h": np.asarray(data.q_h, np.float32),
            "human_action_label": np.asarray(task.human_actions, str),
        },
        "coords": {"step": step_labels(step_session, data.step_t),
                   "state": np.asarray(task.state_labels, str),
                   "human_action_code": np.arange(len(task.human_actions))},
        "dims": {"human_action": ["step"], "step_session": ["step"], "step_participant": ["step"], "step_t": ["step"],
                 "habit": ["participant", "state", "human_action_code"], "q_h": ["state", "human_action_code"],
                 "human_action_label": ["human_action_code"]},
        "attrs": {"task": task.name, "eta_prior": eta_prior, "rationality": rationality,
                  "eps_fixed": float("nan") if eps is None else float(eps),
                  "beta_fixed": float("nan") if beta is None else float(beta),
                  "num_nodes": int(num_nodes), "collapsed": int(bool(collapse))},
    }


def human_policy(task, **_):
    """The blend as a simulated person (`habit.human_policy`; its tables travel in `habit.Params`)."""
    return habit.human_policy(task)


HABIT = HumanModel(
    name="habit",
    description="habit/optimal blend (Koppula et al. Sec. 4, SPEC 8): eta per participant, eps (or beta) shared",
    action_probs=habit.action_probs,
    features=features,
    numpyro_model=numpyro_model,
    log_likelihood=log_likelihood,
    participant_sites=("eta",),
    sharded_fields=("rows",),
    sampler_data=sampler_data,
    options=OPTIONS,
    human_policy=human_policy,
    complete=complete,
    step_log_likelihood=step_log_likelihood,
    prior=prior,
    check=check,
    describe=describe,
    headline=("eta_mean", "eta_concentration", "eps", "beta", "eta"),
)
