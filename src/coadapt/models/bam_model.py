"""BAM as numpyro models, scored on sufficient statistics (SPEC section 3).

A participant's BAM likelihood depends on the logs only through `bam.class_counts`,
and on ``alpha_i`` only through a 1-D function. Three reductions follow:

1. *Counts, not steps*: classes whose log-probability is the same function of
   ``(alpha, eps)`` are merged; classes that do not depend on ``alpha`` at all
   (``act(m_h) = act(m_r)``) are summed over participants into one term for ``eps``.
2. *Collapsing*: in the hierarchical model ``alpha_i`` is integrated out by a fixed
   double-exponential (tanh-sinh) quadrature in logit space,

       p(n_i | mu, kappa, eps) = ∫ Beta(a; mu kappa, (1 - mu) kappa) exp(n_i · log p(a, eps)) da,

   with ``a = sigmoid(pi sinh t)`` on a uniform grid in ``t``; the Beta endpoint
   singularities become a double-exponentially decaying integrand, and the mass beyond
   the last node is added in closed form (``a_lo**A / A``). NUTS samples only
   ``(alpha_mean, alpha_concentration, eps)``.
3. *Unique rows*: participants with identical count rows share one term, weighted by
   multiplicity, so the cost stops growing with P.

``alpha_i`` draws are then taken exactly from ``p(alpha_i | n_i, hyper draw)`` (see
`coadapt.models.bam_conditional`): Rao-Blackwellised, collapsed sampling.

Letters: P participants, U unique count rows, G merged classes (Ga alpha-dependent,
Gi alpha-independent), Q quadrature nodes, Y grid values, S sessions, T steps.

Priors: ``alpha_mean ~ Uniform(0, 1)``; ``alpha_concentration ~ LogNormal(log 5, 1.2)``
(median 5, 95% in [0.5, 50]: from U-shaped to fairly tight populations);
``eps ~ Beta(1, 19)``; ``alpha_i ~ Uniform(0, 1)`` or the grid's uniform weights.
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

from coadapt.errors import ImpossibleObservation
from coadapt.models import bam
from coadapt.models.quadrature import Nodes, beta_log_weights, beta_params, quadrature_nodes  # noqa: F401 - re-exported

CONCENTRATION_LOC = math.log(5.0)
CONCENTRATION_SCALE = 1.2
EPS_PRIOR = (1.0, 19.0)
ALPHA_PRIORS = ("hierarchical", "uniform", "grid")
"""The priors on alpha_i (SPEC section 3): a Beta population, independent uniforms, the paper's grid."""
LOG_ZERO = -1e30
"""Stands for log 0 in products with counts (0 * LOG_ZERO = 0, where 0 * -inf is NaN)."""


# --- merged step classes ----------------------------------------------------------------


class ClassLayout(NamedTuple):
    """Which step classes stand for which merged class (static, hashable).

    Attributes:
      dep: representative class index of each alpha-dependent merged class ``[Ga]``.
      indep: representative class index of each alpha-independent merged class ``[Gi]``.
      group: merged class index of every class ``[C]`` (dep first, then indep).
      num_actions: H.
    """

    dep: tuple
    indep: tuple
    group: tuple
    num_actions: int


def class_layout(num_actions: int) -> ClassLayout:
    """Merge BAM's ``H**3`` step classes by their log-probability function.

    Classes whose ``class_log_probs`` agree at random probe points ``(alpha, eps)`` are
    one merged class; a merged class is alpha-independent when its log-probability does
    not change with alpha.

    Example:
      >>> lay = class_layout(2)
      >>> len(lay.dep), len(lay.indep)     # robot's action, own action | same, other
      (2, 2)
    """
    alphas = jnp.array([0.13, 0.37, 0.71, 0.94])
    epss = jnp.array([0.07, 0.31])
    lp = np.asarray(bam.class_log_probs(alphas[:, None], epss[None, :], num_actions), np.float64)  # [4, 2, C]
    cols = lp.reshape(-1, lp.shape[-1]).T  # [C, 8]
    reps: list[int] = []
    group_of = np.zeros(len(cols), int)
    for c, col in enumerate(cols):
        for g, r in enumerate(reps):
            if np.allclose(col, cols[r], rtol=1e-6, atol=1e-6):
                group_of[c] = g
                break
        else:
            group_of[c] = len(reps)
            reps.append(c)
    varies = [not np.allclose(lp[..., r], lp[:1, :, r], rtol=1e-6, atol=1e-6) for r in reps]
    dep = [g for g in range(len(reps)) if varies[g]]
    indep = [g for g in range(len(reps)) if not varies[g]]
    order = {g: i for i, g in enumerate(dep + indep)}
    return ClassLayout(
        dep=tuple(reps[g] for g in dep),
        indep=tuple(reps[g] for g in indep),
        group=tuple(order[g] for g in group_of),
        num_actions=num_actions,
    )


class CountData(NamedTuple):
    """A study reduced to BAM's sufficient statistics.

    Attributes:
      rows: float ``[U, Ga]`` alpha-dependent merged counts of each unique row.
      multiplicity: float ``[U]`` how many participants have each row.
      fixed_counts: float ``[Gi]`` alpha-independent counts summed over participants.
      row_of_participant: int32 ``[P]`` the unique row of each participant.
    """

    rows: jax.Array
    multiplicity: jax.Array
    fixed_counts: jax.Array
    row_of_participant: jax.Array

    @property
    def num_participants(self) -> int:
        return int(self.row_of_participant.shape[-1])


def merge_counts(counts, layout: ClassLayout):
    """``[..., C]`` class counts -> (``[..., Ga]`` dep counts, ``[..., Gi]`` indep counts)."""
    counts = jnp.asarray(counts, jnp.float32)
    onehot = jax.nn.one_hot(jnp.asarray(layout.group), len(layout.dep) + len(layout.indep), dtype=counts.dtype)
    merged = counts @ onehot
    return merged[..., : len(layout.dep)], merged[..., len(layout.dep) :]


def count_data(counts, layout: ClassLayout, unique: bool = True, pad: bool = False) -> CountData:
    """Reduce ``[P, C]`` class counts to `CountData` (on the host, once).

    Args:
      counts: ``[P, C]`` from `bam.class_counts`.
      layout: from `class_layout`.
      unique: group identical rows (False keeps one row per participant, for vmapped fits).
      pad: pad the unique rows with empty rows of multiplicity 0 to the next power of two,
        so that studies of the same size share compiled samplers.

    Example:
      >>> import numpy as np
      >>> c = np.zeros((3, 8)); c[:, 2] = [4, 4, 1]; c[:, 3] = [1, 1, 5]
      >>> d = count_data(c, class_layout(2))
      >>> d.multiplicity.tolist(), d.row_of_participant.tolist()
      ([1.0, 2.0], [1, 1, 0])
    """
    dep, indep = merge_counts(counts, layout)
    dep = np.asarray(dep)
    if unique:
        rows, inverse, mult = np.unique(dep, axis=0, return_inverse=True, return_counts=True)
    else:
        rows, inverse, mult = dep, np.arange(dep.shape[0]), np.ones(dep.shape[0])
    if pad:
        extra = 2 ** math.ceil(math.log2(max(1, rows.shape[0]))) - rows.shape[0]
        rows = np.concatenate([rows, np.zeros((extra, rows.shape[1]), rows.dtype)])
        mult = np.concatenate([mult, np.zeros(extra)])
    return CountData(
        rows=jnp.asarray(rows, jnp.float32),
        multiplicity=jnp.asarray(mult, jnp.float32),
        fixed_counts=jnp.asarray(np.asarray(indep).sum(axis=0), jnp.float32),
        row_of_participant=jnp.asarray(np.reshape(inverse, -1), jnp.int32),
    )


def dep_log_probs(alpha, eps, layout: ClassLayout):
    """``[..., Ga]`` log-probability of each alpha-dependent merged class (log 0 -> -1e30)."""
    lp = bam.class_log_probs(alpha, eps, layout.num_actions)[..., jnp.asarray(layout.dep, jnp.int32)]
    return jnp.where(jnp.isfinite(lp), lp, LOG_ZERO)


def fixed_log_lik(eps, data: CountData, layout: ClassLayout):
    """The alpha-independent part of the log-likelihood, summed over participants."""
    if not layout.indep:
        return jnp.zeros(())
    lp = bam.class_log_probs(jnp.asarray(0.5), eps, layout.num_actions)[..., jnp.asarray(layout.indep, jnp.int32)]
    lp = jnp.where(jnp.isfinite(lp), lp, LOG_ZERO)
    return jnp.sum(data.fixed_counts * lp, axis=-1)


def row_log_lik(alpha, eps, rows, layout: ClassLayout):
    """``[U, Q]`` alpha-dependent log-likelihood of each row at each of the ``[Q]`` alphas."""
    return rows @ dep_log_probs(alpha, eps, layout).T


# --- quadrature in logit space (coadapt.models.quadrature, shared with other 1-D latents) ---

def collapsed_row_log_lik(alpha_mean, alpha_concentration, eps, rows, layout: ClassLayout, nodes: Nodes):
    """``[U]`` log p(row | alpha_mean, alpha_concentration, eps), alpha integrated out."""
    a, b = beta_params(alpha_mean, alpha_concentration)
    return logsumexp(row_log_lik(nodes.alpha, eps, rows, layout) + beta_log_weights(nodes, a, b), axis=-1)


def grid_row_log_lik(eps, rows, layout: ClassLayout, alpha_grid, log_prior):
    """``[U]`` log p(row | eps) with alpha on a grid, marginalised exactly."""
    return logsumexp(row_log_lik(alpha_grid, eps, rows, layout) + log_prior, axis=-1)


def check_possible(feats: bam.Features, eps: float, session_ids, alpha_values=(0.0, 0.5, 1.0)) -> None:
    """Raise if a logged action has probability zero for every alpha (SPEC section 6).

    BAM's probabilities are affine in alpha, so the endpoints and the middle decide.
    """
    worst = None
    for a in alpha_values:
        alpha = jnp.full((feats.num_participants,), a)
        ll = np.asarray(bam.log_likelihood_steps(alpha, eps, feats))
        worst = ll if worst is None else np.maximum(worst, ll)
    bad = np.argwhere(~np.isfinite(worst) & np.asarray(feats.mask))
    if len(bad):
        where = ", ".join(f"session {session_ids[s]} step {t}" for s, t in bad[:20])
        raise ImpossibleObservation(f"BAM with eps = {eps}: the logged human action has probability zero for every alpha "
                                    f"at {where}{' and more' if len(bad) > 20 else ''}")


# --- the numpyro models -------------------------------------------------------------------


def _eps_site(eps):
    if eps is None:
        return numpyro.sample("eps", dist.Beta(*EPS_PRIOR))
    return jnp.asarray(eps, jnp.float32)


def _hyper_sites():
    mean = numpyro.sample("alpha_mean", dist.Uniform(0.0, 1.0))
    conc = numpyro.sample("alpha_concentration", dist.LogNormal(CONCENTRATION_LOC, CONCENTRATION_SCALE))
    return mean, conc


def bam_counts(
    data: CountData | None = None,
    *,
    layout: ClassLayout,
    alpha_prior: str = "hierarchical",
    eps=None,
    alpha_grid=bam.DEFAULT_ALPHA_GRID,
    nodes: Nodes | None = None,
    num_participants: int | None = None,
):
    """BAM on sufficient statistics; ``alpha_i`` collapsed where it can be.

    * ``hierarchical``: alpha_i integrated out by quadrature (sites ``alpha_mean``,
      ``alpha_concentration``, ``eps``);
    * ``uniform``: explicit ``alpha ~ Uniform(0, 1)`` in the ``participant`` plate;
    * ``grid``: alpha_i on ``alpha_grid`` with uniform weights, summed out exactly.

    With ``data=None`` it is the prior predictive of the parameters: ``alpha`` is
    sampled in the plate for every prior (give ``num_participants``).

    Example:
      >>> import jax, numpy as np
      >>> from numpyro.infer import Predictive
      >>> lay = class_layout(2)
      >>> prior = Predictive(bam_counts, num_samples=3)(jax.random.PRNGKey(0), layout=lay, num_participants=4)
      >>> prior["alpha"].shape
      (3, 4)
    """
    eps_v = _eps_site(eps)
    if data is None:
        if alpha_prior == "hierarchical":
            a, b = beta_params(*_hyper_sites())
        with numpyro.plate("participant", num_participants):
            if alpha_prior == "hierarchical":
                numpyro.sample("alpha", dist.Beta(a, b))
            elif alpha_prior == "uniform":
                numpyro.sample("alpha", dist.Uniform(0.0, 1.0))
            else:
                grid = jnp.asarray(alpha_grid, jnp.float32)
                idx = numpyro.sample("alpha_index", dist.Categorical(logits=jnp.zeros(len(grid))))
                numpyro.deterministic("alpha", grid[idx])
        return
    fixed = fixed_log_lik(eps_v, data, layout)
    if alpha_prior == "hierarchical":
        mean, conc = _hyper_sites()
        nodes = quadrature_nodes() if nodes is None else nodes
        per_row = collapsed_row_log_lik(mean, conc, eps_v, data.rows, layout, nodes)
        numpyro.factor("counts", jnp.sum(data.multiplicity * per_row) + fixed)
    elif alpha_prior == "uniform":
        with numpyro.plate("participant", data.num_participants):
            alpha = numpyro.sample("alpha", dist.Uniform(0.0, 1.0))
        rows = data.rows[data.row_of_participant]  # [P, Ga]
        lp = dep_log_probs(alpha[:, None], eps_v, layout)[:, 0, :]
        numpyro.factor("counts", jnp.sum(rows * lp) + fixed)
    elif alpha_prior == "grid":
        grid = jnp.asarray(alpha_grid, jnp.float32)
        log_prior = jnp.full(grid.shape, -jnp.log(grid.shape[0]))
        per_row = grid_row_log_lik(eps_v, data.rows, layout, grid, log_prior)
        numpyro.factor("counts", jnp.sum(data.multiplicity * per_row) + fixed)
    else:
        raise ValueError(f"unknown alpha_prior {alpha_prior!r} (expected hierarchical, uniform or grid)")


def bam_steps(feats: bam.Features, human_action=None, *, alpha_prior: str = "hierarchical", eps=None):
    """The straightforward BAM model: explicit alpha_i, one likelihood term per step.

    Kept as the reference the collapsed `bam_counts` is measured against
    (``fit(..., collapse=False)``). With ``human_action=None`` it samples actions at
    the logged features (prior predictive).

    Example:
      >>> import jax, numpy as np
      >>> from numpyro.infer import Predictive
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.logs import sessions_from_arrays
      >>> task = table_carrying()
      >>> s = sessions_from_arrays([[4, 4]], [[0, 0]], [[1, 0]], [[True, True]], [0], task)
      >>> f = bam.features(s, task, k=1)
      >>> Predictive(bam_steps, num_samples=2)(jax.random.PRNGKey(0), f)["human_action"].shape
      (2, 1, 2)
    """
    eps_v = _eps_site(eps)
    if alpha_prior == "hierarchical":
        a, b = beta_params(*_hyper_sites())
    with numpyro.plate("participant", feats.num_participants):
        if alpha_prior == "hierarchical":
            alpha = numpyro.sample("alpha", dist.Beta(a, b))
        elif alpha_prior == "uniform":
            alpha = numpyro.sample("alpha", dist.Uniform(0.0, 1.0))
        else:
            raise ValueError(f"bam_steps supports hierarchical and uniform priors, not {alpha_prior!r}")
    alpha_s = alpha[feats.participant][:, None]
    probs = bam.action_probs(alpha_s, eps_v, feats.human_mode_action, feats.robot_mode_action, feats.num_actions)
    with numpyro.plate("session", feats.mask.shape[0], dim=-2), numpyro.plate("step", feats.mask.shape[1], dim=-1):
        # logits, not probs: an exact zero (eps = 0) must not reach a log's gradient
        logits = jnp.maximum(bam.safe_log(probs), LOG_ZERO)
        numpyro.sample("human_action", dist.Categorical(logits=logits).mask(feats.mask), obs=human_action)
