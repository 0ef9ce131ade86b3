"""Simulation-based calibration of the collapsed hierarchical BAM fit.

Each replication draws population parameters from the prior, simulates a study, fits it
by NUTS and records the rank of the true value among the posterior draws. If the fit is
calibrated the ranks are uniform. All replications are fitted at once:
``jax.jit(jax.vmap(one_fit))`` over the replications' sufficient statistics.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer.hmc import hmc
from numpyro.infer.util import constrain_fn, potential_energy, transform_fn
from numpyro.infer.util import get_transforms
from scipy import stats

from coadapt.models.bam_conditional import beta_conditional_draws
from coadapt.models import bam, bam_model as bm
from coadapt.tasks.robots import fixed_robot
from coadapt.tasks.simulate import simulate


class SBCResult(NamedTuple):
    """Ranks and uniformity tests.

    Attributes:
      ranks: name -> int ``[R]`` rank of the truth among ``num_draws`` posterior draws.
      truth: name -> ``[R]`` the true values.
      num_draws: L, ranks lie in ``0..L``.
      chi2_p: name -> p-value of a chi-square test of uniform ranks (``bins`` bins).
      ks_p: name -> p-value of a Kolmogorov-Smirnov test of the jittered ranks.
    """

    ranks: dict
    truth: dict
    num_draws: int
    chi2_p: dict
    ks_p: dict

    def min_p(self) -> float:
        return float(min(min(self.chi2_p.values()), min(self.ks_p.values())))


def uniformity(ranks, num_draws: int, bins: int = 10, seed: int = 0):
    """``(chi-square p, KS p)`` for ranks in ``0..num_draws`` being uniform."""
    ranks = np.asarray(ranks)
    hist = np.histogram(ranks, bins=bins, range=(-0.5, num_draws + 0.5))[0]
    edges = np.linspace(-0.5, num_draws + 0.5, bins + 1)
    expected = np.diff(np.clip(np.floor(edges + 0.5), 0, num_draws + 1)) / (num_draws + 1) * len(ranks)
    chi2 = stats.chisquare(hist, expected * hist.sum() / expected.sum()).pvalue
    u = (ranks + np.random.default_rng(seed).uniform(size=len(ranks))) / (num_draws + 1)
    return float(chi2), float(stats.kstest(u, "uniform").pvalue)


def prior_draws(key, num_replications: int, num_participants: int, eps=None):
    """Population parameters and alphas from the hierarchical model's prior."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    mean = jax.random.uniform(k1, (num_replications,))
    conc = jnp.exp(bm.CONCENTRATION_LOC + bm.CONCENTRATION_SCALE * jax.random.normal(k2, (num_replications,)))
    e = jax.random.beta(k3, *bm.EPS_PRIOR, (num_replications,)) if eps is None else jnp.full((num_replications,), float(eps))
    a, b = bm.beta_params(mean, conc)
    alpha = jax.random.beta(k4, a[:, None], b[:, None], (num_replications, num_participants))
    return {"alpha_mean": mean, "alpha_concentration": conc, "eps": e, "alpha": alpha}


def _one_fit(key, data, *, layout, nodes, eps, warmup, draws):
    """NUTS on one replication's `CountData`; returns constrained draws ``[draws]``."""
    model = partial(bm.bam_counts, layout=layout, eps=eps, nodes=nodes)
    init = {"alpha_mean": jnp.array(0.5), "alpha_concentration": jnp.array(5.0)}
    if eps is None:
        init["eps"] = jnp.array(0.05)
    transforms = get_transforms(model, (data,), {}, init)
    z0 = transform_fn({k: v.inv for k, v in transforms.items()}, init)
    key_init, key_run = jax.random.split(key)
    z0 = jax.tree_util.tree_map(lambda v: v + 0.1 * jax.random.normal(key_init), z0)
    return nuts_draws(model, data, z0, key_run, warmup=warmup, draws=draws)


def nuts_draws(model, data, z0, key, *, warmup: int, draws: int, max_tree_depth: int = 10):
    """Traceable NUTS (numpyro's ``hmc`` kernel under ``lax.scan``) on ``model(data)`` from the
    unconstrained start ``z0``: ``[draws]`` constrained draws of every site. Vmapped over
    replications by the SBC runners."""
    init_kernel, sample_kernel = hmc(potential_fn=lambda z: potential_energy(model, (data,), {}, z), algo="NUTS")
    state = init_kernel(z0, num_warmup=warmup, rng_key=key, max_tree_depth=max_tree_depth)

    def step(state, _):
        state = sample_kernel(state)
        return state, state.z

    state, _ = jax.lax.scan(step, state, None, length=warmup)
    _, zs = jax.lax.scan(step, state, None, length=draws)
    return jax.vmap(lambda z: constrain_fn(model, (data,), {}, z))(zs)


def sbc(task=None, *, num_replications: int = 100, num_participants: int = 20, num_sessions: int = 3, max_steps: int = 25,
        k: int = 3, fit_k: int | None = None, eps: float | None = None, robot=None, warmup: int = 300, draws: int = 200,
        thin: int = 2, participant: int = 0, seed: int = 0, bins: int = 10) -> SBCResult:
    """Simulation-based calibration of ``fit(..., alpha_prior="hierarchical")``.

    Args:
      task: the task (default table-carrying with ``max_steps``).
      num_replications, num_participants, num_sessions, max_steps: the simulated studies.
      k: history length that generates the data; ``fit_k``: the one fitted (default ``k``;
        a different value is a deliberately wrong model, the negative control).
      eps: fixed noise (generated and fitted), or None to draw it from its prior and infer it.
      robot: the robot of the studies (default the Fixed robot, which creates disagreements).
      warmup, draws, thin: NUTS per replication; ranks are among ``draws // thin`` draws.
      participant: whose alpha is ranked.
      seed: the seed of everything.

    Returns:
      `SBCResult` for ``alpha_mean``, ``alpha_concentration``, ``eps`` (if inferred)
      and ``alpha[participant]``.

    Example:
      >>> r = sbc(num_replications=8, num_participants=5, warmup=100, draws=40)
      >>> r.ranks["alpha_mean"].shape, r.num_draws
      ((8,), 20)
    """
    from coadapt.tasks import table_carrying

    task = table_carrying(max_steps=max_steps) if task is None else task
    robot = fixed_robot(task) if robot is None else robot
    fit_k = k if fit_k is None else fit_k
    key_prior, key_sim, key_fit, key_alpha = jax.random.split(jax.random.PRNGKey(seed), 4)
    truth = prior_draws(key_prior, num_replications, num_participants, eps)
    n_all = num_replications * num_participants
    params = bam.Params(truth["alpha"].reshape(-1), jnp.repeat(truth["eps"], num_participants),
                        jnp.full((n_all,), task.preferred_mode, jnp.int32))
    logs, _ = simulate(task, robot, bam.human_policy(task, k), params, key_sim, num_sessions, max_steps)
    counts = bam.class_counts(bam.features(logs, task, k=fit_k))  # [R * P, C]
    layout = bm.class_layout(len(task.human_actions))
    dep, indep = bm.merge_counts(counts.reshape(num_replications, num_participants, -1), layout)
    data = bm.CountData(dep, jnp.ones(dep.shape[:2]), indep.sum(1),
                        jnp.broadcast_to(jnp.arange(num_participants, dtype=jnp.int32), (num_replications, num_participants)))
    nodes = bm.quadrature_nodes()
    one = partial(_one_fit, layout=layout, nodes=nodes, eps=eps, warmup=warmup, draws=draws)
    post = jax.jit(jax.vmap(one))(jax.random.split(key_fit, num_replications), data)
    post = {name: v[:, ::thin] for name, v in post.items()}
    eps_post = post["eps"] if eps is None else jnp.full(post["alpha_mean"].shape, float(eps))
    alpha_p = jax.vmap(lambda kk, m, c, e, rows: beta_conditional_draws(kk, m, c, e, rows[participant:participant + 1], jnp.zeros(1, jnp.int32), layout, nodes)[:, 0])(
        jax.random.split(key_alpha, num_replications), post["alpha_mean"], post["alpha_concentration"], eps_post, data.rows)
    post[f"alpha[{participant}]"] = alpha_p
    true = {"alpha_mean": truth["alpha_mean"], "alpha_concentration": truth["alpha_concentration"],
            f"alpha[{participant}]": truth["alpha"][:, participant]}
    if eps is None:
        true["eps"] = truth["eps"]
    num_draws = int(post["alpha_mean"].shape[1])
    rng = np.random.default_rng(seed)

    def rank(draws_, v):  # ties (e.g. draws at exactly 0) get a uniformly random rank among them
        below = np.asarray((draws_ < v[:, None]).sum(1))
        tied = np.asarray((draws_ == v[:, None]).sum(1))
        return below + rng.integers(0, tied + 1)

    ranks = {name: rank(post[name], v) for name, v in true.items()}
    tests = {name: uniformity(r, num_draws, bins, seed) for name, r in ranks.items()}
    return SBCResult(ranks, {n: np.asarray(v) for n, v in true.items()}, num_draws,
                     {n: t[0] for n, t in tests.items()}, {n: t[1] for n, t in tests.items()})
