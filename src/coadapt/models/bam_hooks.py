"""BAM in the shared fit pipeline: its data, options and hooks, registered as ``"bam"``.

The pipeline (`coadapt.inference.fit`) samples `numpyro_model`; BAM's special steps are
hooks: with the hierarchical prior ``alpha_i`` is integrated out of the sampled model and
drawn afterwards from its exact conditional (`complete`, Rao-Blackwellised); the
participant log-likelihood integrates ``alpha_i`` out against its prior given each
population draw (`log_likelihood`, the registry's contract); `step_log_likelihood` gives
the per-step values at each draw's ``alpha_i``.

Letters: D draws, P participants, U unique count rows, N logged steps, Q quadrature nodes.
"""

from __future__ import annotations

from functools import lru_cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.models import bam, bam_conditional as conditional, bam_model as bm
from coadapt.models.quadrature import beta_params
from coadapt.models.registry import HumanModel, Option, step_labels


class BamData(NamedTuple):
    """Everything BAM's model and hooks need, computed once from the logs.

    Attributes:
      steps: `bam.Features` per step (arrays ``[S, T]``).
      counts: `bam_model.CountData`, unique rows padded to a power of two.
      participant_indep: ``[P, Gi]`` each participant's alpha-independent merged counts.
      class_counts: ``[P, C]`` raw class counts.
      layout: the merged-class layout (static).
      nodes: quadrature nodes.
      grid: ``[Y]`` the alpha grid; grid_log_prior: ``[Y]``.
    """

    steps: bam.Features
    counts: bm.CountData
    participant_indep: jax.Array
    class_counts: jax.Array
    layout: bm.ClassLayout
    nodes: bm.Nodes
    grid: jax.Array
    grid_log_prior: jax.Array


def _parse_grid(text: str) -> tuple:
    return tuple(float(v) for v in text.split(","))


def _parse_eps(text: str):
    return None if text.lower() in ("none", "infer") else float(text)


OPTIONS = (
    Option("k", 3, "history length: the person looks at the last k steps", parse=int,
           check=lambda v: None if isinstance(v, (int, np.integer)) and v >= 1 else "an integer >= 1 expected"),
    Option("alpha_prior", "hierarchical", "prior on each alpha_i: a Beta population, independent uniforms, or the grid",
           choices=bm.ALPHA_PRIORS),
    Option("alpha_grid", tuple(bam.DEFAULT_ALPHA_GRID), "alpha values of the grid prior (comma-separated)",
           parse=_parse_grid, check=bam.check_alpha_grid),
    Option("eps", None, "fix the noise eps (default: inferred, Beta(1, 19) prior)", parse=_parse_eps,
           check=lambda v: None if v is None or 0.0 <= float(v) <= 1.0 else "must lie in [0, 1]"),
    Option("collapse", True, "score sufficient statistics with alpha_i integrated out; False: the per-step "
           "reference model with explicit alpha_i", cli=False),
    Option("num_nodes", 128, "quadrature nodes for the collapsed integrals", parse=int,
           check=lambda v: None if v >= 8 else "at least 8 nodes"),
    Option("preferred_mode", None, "the participants' preferred mode index (default: the task's)", cli=False),
)


def features(sessions, task, *, k=3, alpha_grid=bam.DEFAULT_ALPHA_GRID, num_nodes=128, preferred_mode=None, **_) -> BamData:
    """`BamData` of the logs (BAM features, class counts, unique rows, quadrature nodes)."""
    feats = bam.features(sessions, task, k=int(k), preferred_mode=preferred_mode)
    layout = bm.class_layout(feats.num_actions)
    counts = bam.class_counts(feats)
    grid = jnp.asarray(alpha_grid, jnp.float32)
    return BamData(
        steps=feats,
        counts=bm.count_data(counts, layout, pad=True),
        participant_indep=bm.merge_counts(counts, layout)[1],
        class_counts=counts,
        layout=layout,
        nodes=bm.quadrature_nodes(int(num_nodes)),
        grid=grid,
        grid_log_prior=jnp.full(grid.shape, -jnp.log(grid.shape[0])),
    )


def numpyro_model(data: BamData, *, alpha_prior="hierarchical", eps=None, alpha_grid=bam.DEFAULT_ALPHA_GRID,
                  collapse=True, **_):
    """The sampled model: `bam_model.bam_counts` (collapsed) or `bam_model.bam_steps` (reference)."""
    if collapse:
        bm.bam_counts(data.counts, layout=data.layout, alpha_prior=alpha_prior, eps=eps, alpha_grid=tuple(alpha_grid),
                      nodes=data.nodes)
    else:
        if alpha_prior == "grid":
            raise ValueError("the grid prior is always marginalised exactly; use collapse=True")
        bm.bam_steps(data.steps, data.steps.human_action, alpha_prior=alpha_prior, eps=eps)


def sampler_data(data: BamData, *, collapse=True, **_) -> BamData:
    """What the collapsed model reads: the count rows (not the per-step features, 0.3 GB per
    million participants, which every NUTS chunk would otherwise copy to every device)."""
    return data._replace(steps=None, participant_indep=None, class_counts=None) if collapse else data


def _eps_draws(draws, eps, num):
    return draws["eps"] if eps is None else jnp.full((num,), float(eps), jnp.float32)


def complete(key, data: BamData, draws: dict, num_draws: int, *, alpha_prior="hierarchical", eps=None, **_) -> dict:
    """Add each participant's alpha (exact conditional draws when it was integrated out)."""
    num = num_draws
    out = dict(draws)
    if "alpha" in draws:
        return out
    eps_d = _eps_draws(draws, eps, num)
    rows, row_of = data.counts.rows, data.counts.row_of_participant
    if alpha_prior == "hierarchical":
        out["alpha"] = conditional.beta_conditional_draws(key, draws["alpha_mean"], draws["alpha_concentration"], eps_d,
                                                          rows, row_of, data.layout, data.nodes)
    else:
        out["alpha"] = conditional.grid_conditional_draws(key, eps_d, rows, row_of, data.layout, data.grid,
                                                          data.grid_log_prior)[0]
    return out


def log_likelihood(data: BamData, draws: dict, *, alpha_prior="hierarchical", eps=None, **_):
    """``[D, P]`` log p(participant i's steps | population draw), alpha_i integrated out."""
    num = draws["alpha"].shape[0]
    eps_d = _eps_draws(draws, eps, num)
    hyper = (draws.get("alpha_mean", jnp.zeros(num)), draws.get("alpha_concentration", jnp.ones(num)))
    return _participant_log_lik(alpha_prior, hyper, eps_d, data.counts, data.participant_indep, data.layout, data.nodes,
                                data.grid, data.grid_log_prior)


def step_log_likelihood(data: BamData, draws: dict, *, eps=None, **_):
    """``[D, N]`` log p(a_t | alpha_i, eps) of every logged step at each draw."""
    num = draws["alpha"].shape[0]
    step_index = jnp.asarray(np.flatnonzero(np.asarray(data.steps.mask).reshape(-1)))
    f = data.steps
    return _step_log_lik(draws["alpha"], _eps_draws(draws, eps, num), f.human_mode_action, f.robot_mode_action,
                         f.human_action, f.mask, f.participant, step_index, num_actions=f.num_actions)


def prior(key, data: BamData, num_draws: int, *, alpha_prior="hierarchical", eps=None, alpha_grid=bam.DEFAULT_ALPHA_GRID, **_):
    """Draws of every posterior variable from the prior (the model with ``data=None``).

    With the hierarchical prior each ``alpha_i | population ~ Beta`` is drawn by NumPy's
    Beta sampler, seeded from ``key`` (JAX's takes seconds per million draws on CPU, and the
    posterior's inverse-CDF sampler would compile once more for the prior's shapes:
    3 s of a 100,000-participant fit).
    """
    key_model, key_alpha = jax.random.split(key)
    num_p = int(data.steps.num_participants)
    hierarchical = alpha_prior == "hierarchical"
    sample = _prior_program(data.layout, alpha_prior, None if eps is None else float(eps), tuple(map(float, alpha_grid)),
                            1 if hierarchical else num_p, int(num_draws))
    out = {name: v for name, v in sample(key_model).items() if name != "alpha_index"}
    if hierarchical:
        a, b = (np.asarray(v, np.float64)[:, None] for v in beta_params(out["alpha_mean"], out["alpha_concentration"]))
        rng = np.random.default_rng(np.asarray(jax.random.key_data(key_alpha)).astype(np.uint32).tolist())
        out["alpha"] = rng.beta(a, b, size=(int(num_draws), num_p)).astype(np.float32)
    return out


@lru_cache(maxsize=16)
def _prior_program(layout, alpha_prior, eps, alpha_grid, num_participants, num_draws):
    from numpyro.infer import Predictive

    predictive = Predictive(bm.bam_counts, num_samples=num_draws, parallel=True)
    return jax.jit(lambda key: predictive(key, None, layout=layout, alpha_prior=alpha_prior, eps=eps, alpha_grid=alpha_grid,
                                          num_participants=num_participants))


def check(data: BamData, sessions, *, eps=None, alpha_prior="hierarchical", alpha_grid=bam.DEFAULT_ALPHA_GRID, **_):
    """Refuse logs with an action impossible under every alpha (only possible with eps fixed)."""
    if eps is not None:
        values = tuple(map(float, alpha_grid)) if alpha_prior == "grid" else (0.0, 0.5, 1.0)
        bm.check_possible(data.steps, float(eps), np.asarray(sessions.session_ids), alpha_values=values)


def describe(data: BamData, sessions, task, *, k=3, alpha_prior="hierarchical", eps=None, alpha_grid=bam.DEFAULT_ALPHA_GRID,
             collapse=True, num_nodes=128, **_) -> dict:
    """The observed actions (with their labels), where each step is, and the fit's settings."""
    mask = np.asarray(data.steps.mask)
    step_index = np.flatnonzero(mask.reshape(-1))
    s_idx, t_idx = np.divmod(step_index, mask.shape[1])
    session_ids = np.asarray(sessions.session_ids).astype(str)
    participant_ids = np.asarray(sessions.participant_ids).astype(str)
    step_session = session_ids[s_idx]
    return {
        "observed": {"human_action": np.asarray(data.steps.human_action).reshape(-1)[step_index]},
        "constant": {
            "step_session": step_session,
            "step_participant": participant_ids[np.asarray(data.steps.participant)[s_idx]],
            "step_t": t_idx.astype(np.int64),
            "class_counts": np.asarray(data.class_counts),
            "human_action_label": np.asarray(task.human_actions, str),
        },
        "coords": {"step": step_labels(step_session, t_idx),
                   "human_action_code": np.arange(len(task.human_actions))},
        "dims": {"human_action": ["step"], "step_session": ["step"], "step_participant": ["step"], "step_t": ["step"],
                 "class_counts": ["participant", "step_class"], "human_action_label": ["human_action_code"]},
        "attrs": {"k": int(k), "alpha_prior": alpha_prior, "eps_fixed": float("nan") if eps is None else float(eps),
                  "alpha_grid": np.asarray(alpha_grid, np.float64), "collapsed": int(bool(collapse)),
                  "num_nodes": int(num_nodes), "task": task.name},
    }


@partial(jax.jit, static_argnames=("num_actions",))
def _step_log_lik(alpha_d, eps_d, human_mode_action, robot_mode_action, human_action, mask, participant, step_index,
                  num_actions):
    feats = bam.Features(human_mode_action, robot_mode_action, human_action, mask, participant, num_actions, alpha_d.shape[1])
    one = lambda args: bam.log_likelihood_steps(args[0], args[1], feats).reshape(-1)[step_index]  # noqa: E731
    return jax.lax.map(one, (alpha_d, eps_d), batch_size=64)


@partial(jax.jit, static_argnames=("alpha_prior", "layout"))
def _participant_log_lik(alpha_prior, hyper, eps_d, counts, indep_p, layout, nodes, grid, log_prior):
    mean_d, conc_d = hyper

    def one(args):
        mean, conc, e = args
        if alpha_prior == "hierarchical":
            rows = bm.collapsed_row_log_lik(mean, conc, e, counts.rows, layout, nodes)
        elif alpha_prior == "uniform":
            rows = bm.collapsed_row_log_lik(0.5, 2.0, e, counts.rows, layout, nodes)
        else:
            rows = bm.grid_row_log_lik(e, counts.rows, layout, grid, log_prior)
        fixed = bm.fixed_log_lik(e, bm.CountData(counts.rows, counts.multiplicity, indep_p, counts.row_of_participant), layout)
        return rows[counts.row_of_participant] + fixed

    return jax.lax.map(one, (mean_d, conc_d, eps_d), batch_size=16)


BAM = HumanModel(
    name="bam",
    description="bounded-memory adaptation model (BAM paper Sec. IV): alpha per participant, eps shared",
    action_probs=bam.action_probs,
    features=features,
    numpyro_model=numpyro_model,
    log_likelihood=log_likelihood,
    participant_sites=("alpha",),
    options=OPTIONS,
    human_policy=bam.human_policy,
    complete=complete,
    step_log_likelihood=step_log_likelihood,
    prior=prior,
    check=check,
    describe=describe,
    sharded_fields=("counts.rows", "counts.multiplicity"),
    sampler_data=sampler_data,
)
