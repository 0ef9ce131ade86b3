"""The habit/optimal blend as a numpyro model, scored on unique rows with ``eta_i`` integrated out.

A participant's joint steps enter the likelihood only through ``(x, a)`` pairs: the step's
probability is ``eta_i pi_d,i(x, a) + (1 - eta_i) pi_e(x, a; theta)`` (`habit.action_probs`),
``theta`` being ``eps`` (eps-optimal) or ``beta`` (Boltzmann). Steps of one participant with
the same ``(x, a)`` are one row with a multiplicity, so the cost grows with the distinct
pairs, not the steps. With the hierarchical prior ``eta_i ~ Beta(mu kappa, (1 - mu) kappa)``
is integrated out on the quadrature nodes of `coadapt.models.quadrature`,

    p(rows_i | mu, kappa, theta) = ∫ Beta(u; mu kappa, (1 - mu) kappa) prod_rows p(a | u, theta)^n du,

so NUTS samples only ``(eta_mean, eta_concentration, eps)``; ``eta_i`` draws come afterwards
from their exact conditional (`quadrature.conditional_draws`). With ``eta_prior="uniform"``
the same integral has a Beta(1, 1).

Priors: ``eta_mean ~ Uniform(0, 1)``; ``eta_concentration ~ LogNormal(log 5, 1.2)`` (as BAM's
alpha population); ``eps ~ Beta(1, 19)``; ``beta ~ LogNormal(0, 1)``.

Letters: U rows, P participants, Q quadrature nodes, H human actions, N joint steps.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jax.scipy.special import logsumexp

from coadapt.models import habit
from coadapt.models.quadrature import Nodes, beta_log_weights, beta_params

CONCENTRATION_LOC = math.log(5.0)
CONCENTRATION_SCALE = 1.2
EPS_PRIOR = (1.0, 19.0)
BETA_PRIOR = (0.0, 1.0)
ETA_PRIORS = ("hierarchical", "uniform")
TINY = 1e-30
"""Floor of a row's probability inside the log: keeps gradients finite at the tail nodes (u = 0, 1)."""


class Rows(NamedTuple):
    """Unique ``(participant, state, action)`` rows of the joint steps, padded to a power of two.

    Attributes:
      participant: int32 ``[U]`` the row's participant (0 on padding).
      count: float32 ``[U]`` how many steps the row stands for (0 on padding).
      habit: float32 ``[U]`` ``pi_d,i(x, a)`` (1 on padding).
      action: int32 ``[U]`` the action ``a``.
      optimal: `habit.Optimal` rows ``[U, H]`` at the row's state (one-hot on padding).
    """

    participant: jax.Array
    count: jax.Array
    habit: jax.Array
    action: jax.Array
    optimal: habit.Optimal


def rows_from_steps(participant, state, action, habit_tables, optimal_tables: habit.Optimal, pad: bool = True):
    """`Rows` of the steps and the row of every step.

    Args:
      participant, state, action: int ``[N]`` the joint steps.
      habit_tables: ``[P, X, H]`` every participant's habit.
      optimal_tables: `habit.Optimal` ``[X, H]`` tables.
      pad: pad the rows to a power of two (fits of similar sizes share one compiled sampler).

    Returns:
      ``(rows, step_row [N])``.
    """
    participant, state, action = (np.asarray(v, np.int64) for v in (participant, state, action))
    num_x, num_h = np.shape(optimal_tables.valid)
    code = (participant * num_x + state) * num_h + action
    unique, step_row, count = np.unique(code, return_inverse=True, return_counts=True)
    p_u, rest = np.divmod(unique, num_x * num_h)
    x_u, a_u = np.divmod(rest, num_h)
    habit_u = np.asarray(habit_tables)[p_u, x_u, a_u]
    tables = [np.asarray(t)[x_u] for t in optimal_tables]
    size = len(unique)
    if pad:
        full = 2 ** math.ceil(math.log2(max(1, size)))
        extra = full - size
        one_hot = np.zeros((extra, num_h), np.float32)
        one_hot[:, 0] = 1.0
        p_u, a_u = np.concatenate([p_u, np.zeros(extra, np.int64)]), np.concatenate([a_u, np.zeros(extra, np.int64)])
        count = np.concatenate([count, np.zeros(extra)])
        habit_u = np.concatenate([habit_u, np.ones(extra)])
        tables = [np.concatenate([t, one_hot]) for t in tables]
    rows = Rows(jnp.asarray(p_u, jnp.int32), jnp.asarray(count, jnp.float32), jnp.asarray(habit_u, jnp.float32),
                jnp.asarray(a_u, jnp.int32), habit.Optimal(*(jnp.asarray(t, jnp.float32) for t in tables)))
    return rows, np.asarray(step_row, np.int64)


def row_optimal(rows: Rows, rationality: str, eps=None, beta=None):
    """``[U]`` the optimal model's probability of each row's action (`habit.optimal_probs`)."""
    probs = habit.optimal_probs(rows.optimal, rationality, eps=eps, beta=beta)
    return jnp.take_along_axis(probs, rows.action[:, None], axis=-1)[:, 0]


def node_log_lik(rows: Rows, optimal_u, u, num_participants: int):
    """``[P, Q]`` each participant's log-likelihood at ``eta = u`` (``[Q]`` values)."""
    p = habit.action_probs(u[None, :], rows.habit[:, None], optimal_u[:, None])  # [U, Q]
    ll = rows.count[:, None] * jnp.log(jnp.maximum(p, TINY))
    return jax.ops.segment_sum(ll, rows.participant, num_segments=num_participants)


def theta_site(rationality: str, eps=None, beta=None):
    """Sample (or fix) the optimal model's parameter: ``eps`` or ``beta``."""
    if rationality == "eps":
        return numpyro.sample("eps", dist.Beta(*EPS_PRIOR)) if eps is None else jnp.asarray(eps, jnp.float32)
    return numpyro.sample("beta", dist.LogNormal(*BETA_PRIOR)) if beta is None else jnp.asarray(beta, jnp.float32)


def eta_hyper(eta_prior: str):
    """``(a, b)`` of the Beta prior on each ``eta_i``: sampled population sites, or Beta(1, 1)."""
    if eta_prior == "hierarchical":
        mean = numpyro.sample("eta_mean", dist.Uniform(0.0, 1.0))
        conc = numpyro.sample("eta_concentration", dist.LogNormal(CONCENTRATION_LOC, CONCENTRATION_SCALE))
        return beta_params(mean, conc)
    return jnp.float32(1.0), jnp.float32(1.0)


def habit_rows(rows: Rows, *, num_participants: int, nodes: Nodes, eta_prior: str = "hierarchical",
               rationality: str = "eps", eps=None, beta=None):
    """The blend on unique rows, ``eta_i`` integrated out (sites ``eta_mean``, ``eta_concentration``,
    ``eps`` or ``beta``; none with the uniform prior and the parameter fixed).

    Example:
      >>> import jax, numpy as np
      >>> from numpyro.infer import Predictive
      >>> from coadapt.models.quadrature import quadrature_nodes
      >>> opt = habit.Optimal(*(np.ones((1, 2), np.float32),) * 3)
      >>> rows, _ = rows_from_steps([0], [0], [1], np.full((1, 1, 2), 0.5), opt)
      >>> draws = Predictive(habit_rows, num_samples=3)(jax.random.PRNGKey(0), rows, num_participants=1,
      ...                                                nodes=quadrature_nodes())
      >>> sorted(k for k in draws if not k.startswith("_"))
      ['eps', 'eta_concentration', 'eta_mean', 'habit']
    """
    theta = theta_site(rationality, eps, beta)
    a, b = eta_hyper(eta_prior)
    optimal_u = row_optimal(rows, rationality, eps=theta, beta=theta)
    ll = node_log_lik(rows, optimal_u, nodes.alpha, num_participants)
    numpyro.factor("habit", logsumexp(ll + beta_log_weights(nodes, a, b), axis=-1).sum())


def habit_steps(rows: Rows, step_row, *, num_participants: int, eta_prior: str = "hierarchical", rationality: str = "eps",
                eps=None, beta=None):
    """The reference model, step by step with explicit ``eta_i`` (what `habit_rows` must equal).

    Each joint step ``t`` (row ``step_row[t]``) adds ``log(eta_i pi_d + (1 - eta_i) pi_e)`` of its
    action; ``eta_i ~ Beta(a, b)`` is sampled under ``numpyro.plate("participant", P)``.
    """
    theta = theta_site(rationality, eps, beta)
    a, b = eta_hyper(eta_prior)
    with numpyro.plate("participant", num_participants):
        eta = numpyro.sample("eta", dist.Beta(a, b))
    step_row = jnp.asarray(step_row)
    optimal_u = row_optimal(rows, rationality, eps=theta, beta=theta)
    p = habit.action_probs(eta[rows.participant[step_row]], rows.habit[step_row], optimal_u[step_row])
    numpyro.factor("habit", jnp.log(jnp.maximum(p, TINY)).sum())
