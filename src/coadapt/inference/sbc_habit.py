"""Simulation-based calibration of the hierarchical habit/optimal blend (`coadapt.models.habit_model`).

Each replication draws the population ``(eta_mean, eta_concentration, eps)`` from the prior
of `habit_model.habit_rows` (``Uniform(0, 1)``, ``LogNormal(CONCENTRATION_LOC,
CONCENTRATION_SCALE)``, ``Beta(*EPS_PRIOR)``) and every person's ``eta_i ~ Beta(mean conc,
(1 - mean) conc)``; the people of all replications are simulated in one call of
`habit.simulate_study` (solo sessions by their own style, then joint ones with a random
robot, each person with their replication's ``eps``). Each replication's joint steps become
`habit_model.Rows` exactly as the fit pipeline builds them (`habit_hooks.features`: habits
counted from the solo sessions, `habit_model.rows_from_steps`), padded to one common size
with rows of count 0. All replications are fitted at once by NUTS on the collapsed model
(``jax.jit(jax.vmap(one_fit))`` over a hand-built numpyro ``hmc`` kernel, as
`coadapt.inference.sbc` does for BAM); ``eta[participant]`` is then drawn from its exact
conditional given each posterior draw (`quadrature.chunked_draws`, as the ``complete`` hook
does) and the truth of every quantity is ranked among the draws.

Negative controls (a deliberately wrong fit of the same data): ``fit_eps`` fixes the fit's
``eps`` (e.g. 0.4 while the data's come from Beta(1, 19)); ``fit_habits="uniform"`` replaces
every person's habit by the uniform policy over the valid actions.

Measured with jax 0.10.2 and numpyro 0.22 on CPU (float32), one chain per replication of
150 warmup + 200 draws thinned by 2 (100 ranked draws), random robot, seed 0; the smallest
of the chi-square and KS p-values:

* the right model, the defaults (R = 100 replications of 6 people x (5 solo + 5 joint
  sessions)): 0.115 (chi-square of ``eta_concentration``), 143 s on two loaded cores;
  with 10 people per replication: 0.28 (200 warmup), 0.035 (150 warmup);
* uniform habits fitted (the slow test's control): 1e-33 (``eta_mean``) with R = 30 and
  100 warmup + 100 draws; 4e-113 with R = 100 of 10 people;
* ``fit_eps=0.4`` (data from Beta(1, 19)) is a weak control at these sizes: 0.23 with
  R = 30 of 6 people, 0.0077 with R = 100 of 10 (``eta_mean``; ``eta[0]`` 0.024): a
  wrong eps is absorbed mostly by the population's ``eta``.

Letters: R replications, P participants per replication, U rows, Q nodes, L ranked draws.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer.util import get_transforms, transform_fn

from coadapt.errors import InputError
from coadapt.inference.sbc import SBCResult, nuts_draws, uniformity
from coadapt.models import habit, habit_model as hm
from coadapt.models.quadrature import beta_params, chunked_draws, quadrature_nodes

FIT_HABITS = ("solo", "uniform")


def prior_draws(key, num_replications: int, num_participants: int, eps=None) -> dict:
    """Population parameters and every ``eta_i`` from the hierarchical model's prior.

    Returns:
      ``{"eta_mean": [R], "eta_concentration": [R], "eps": [R], "eta": [R, P]}`` (``eps``
      constant when given).

    Example:
      >>> d = prior_draws(jax.random.PRNGKey(0), 3, 4)
      >>> {k: v.shape for k, v in d.items()}
      {'eta_mean': (3,), 'eta_concentration': (3,), 'eps': (3,), 'eta': (3, 4)}
    """
    k1, k2, k3, k4 = jax.random.split(key, 4)
    mean = jax.random.uniform(k1, (num_replications,))
    conc = jnp.exp(hm.CONCENTRATION_LOC + hm.CONCENTRATION_SCALE * jax.random.normal(k2, (num_replications,)))
    e = (jax.random.beta(k3, *hm.EPS_PRIOR, (num_replications,)) if eps is None
         else jnp.full((num_replications,), float(eps), jnp.float32))
    a, b = beta_params(mean, conc)
    eta = jax.random.beta(k4, a[:, None], b[:, None], (num_replications, num_participants))
    return {"eta_mean": mean, "eta_concentration": conc, "eps": e, "eta": eta}


def pad_rows(rows: hm.Rows, size: int) -> hm.Rows:
    """`habit_model.Rows` padded to ``size`` rows as `rows_from_steps` pads (count 0, habit 1, one-hot at 0).

    Example:
      >>> import numpy as np
      >>> opt = habit.Optimal(*(np.ones((1, 2), np.float32),) * 3)
      >>> rows, _ = hm.rows_from_steps([0, 0], [0, 0], [1, 1], np.full((1, 1, 2), 0.5), opt, pad=False)
      >>> pad_rows(rows, 4).count.tolist()
      [2.0, 0.0, 0.0, 0.0]
    """
    num = int(np.shape(rows.count)[0])
    if size < num:
        raise InputError(f"pad_rows: {num} rows do not fit in {size}")
    extra = size - num
    num_h = int(np.shape(rows.optimal.valid)[1])
    one_hot = np.zeros((extra, num_h), np.float32)
    one_hot[:, 0] = 1.0

    def grow(v, fill):
        v = np.asarray(v)
        return jnp.asarray(np.concatenate([v, np.full((extra,) + v.shape[1:], fill, v.dtype)]))

    return hm.Rows(grow(rows.participant, 0), grow(rows.count, 0.0), grow(rows.habit, 1.0), grow(rows.action, 0),
                   habit.Optimal(*(jnp.asarray(np.concatenate([np.asarray(t), one_hot])) for t in rows.optimal)))


def replication_rows(sessions, task, num_replications: int, num_participants: int, fit_habits: str = "solo") -> hm.Rows:
    """Stacked ``[R, U]`` `habit_model.Rows` of a study whose participants are ``R`` blocks of ``P``.

    Participant ``g`` of ``sessions`` is person ``g % P`` of replication ``g // P``; each
    replication's rows are built as `habit_hooks.features` builds a fit's (habits from the
    solo sessions, or uniform ones with ``fit_habits="uniform"``), then padded to the
    largest replication's size rounded up to a power of two.
    """
    if fit_habits not in FIT_HABITS:
        raise InputError(f"fit_habits={fit_habits!r}: expected one of {', '.join(FIT_HABITS)}")
    if sessions.num_participants != num_replications * num_participants:
        raise InputError(f"replication_rows: {sessions.num_participants} participants are not {num_replications} "
                         f"replications x {num_participants}")
    valid = habit.human_valid(task)
    if fit_habits == "solo":
        tables = habit.participant_habits(sessions, task)
    else:
        tables = np.broadcast_to(habit.habit_probs(np.zeros(valid.shape), valid),
                                 (sessions.num_participants,) + valid.shape)
    opt = habit.optimal(task)
    cond = np.asarray(sessions.condition).astype(str)
    s_idx, t_idx = np.nonzero(np.asarray(sessions.mask, bool) & (cond == habit.JOINT)[:, None])
    person = np.asarray(sessions.participant)[s_idx]
    state = np.asarray(sessions.state)[s_idx, t_idx]
    action = np.asarray(sessions.human_action)[s_idx, t_idx]
    rep, local = np.divmod(person, num_participants)
    parts = []
    for r in range(num_replications):
        sel = rep == r
        rows, _ = hm.rows_from_steps(local[sel], state[sel], action[sel],
                                     tables[r * num_participants:(r + 1) * num_participants], opt, pad=False)
        parts.append(rows)
    size = 2 ** math.ceil(math.log2(max(1, max(int(p.count.shape[0]) for p in parts))))
    return jax.tree_util.tree_map(lambda *v: jnp.asarray(np.stack(v)), *(pad_rows(p, size) for p in parts))


def _one_fit(key, rows, *, num_participants, nodes, eps, warmup, draws, max_tree_depth):
    """NUTS on one replication's rows; returns constrained draws ``[draws]`` of every site."""
    model = partial(hm.habit_rows, num_participants=num_participants, nodes=nodes, eps=eps)
    init = {"eta_mean": jnp.array(0.5), "eta_concentration": jnp.array(5.0)}
    if eps is None:
        init["eps"] = jnp.array(0.05)
    transforms = get_transforms(model, (rows,), {}, init)
    z0 = transform_fn({k: v.inv for k, v in transforms.items()}, init)
    key_init, key_run = jax.random.split(key)
    z0 = {k: v + 0.1 * jax.random.normal(jax.random.fold_in(key_init, i))
          for i, (k, v) in enumerate(sorted(z0.items()))}
    return nuts_draws(model, rows, z0, key_run, warmup=warmup, draws=draws, max_tree_depth=max_tree_depth)


def _eta_draws(key, rows, mean, conc, theta, *, participant, num_participants, nodes):
    """``[L]`` exact conditional draws of ``eta[participant]`` given each posterior draw."""
    a, b = beta_params(mean, conc)

    def ll(t):
        return hm.node_log_lik(rows, hm.row_optimal(rows, "eps", eps=t), nodes.alpha, num_participants)

    return chunked_draws(key, ll, theta, a, b, jnp.array([participant]), nodes)[:, 0]


@partial(jax.jit, static_argnames=("num_participants", "eps", "warmup", "draws", "max_tree_depth"))
def _fit_all(keys, rows, nodes, *, num_participants, eps, warmup, draws, max_tree_depth):
    """Every replication's NUTS run at once (compiled once per sizes and settings)."""
    one = partial(_one_fit, num_participants=num_participants, nodes=nodes, eps=eps, warmup=warmup, draws=draws,
                  max_tree_depth=max_tree_depth)
    return jax.vmap(one)(keys, rows)


@partial(jax.jit, static_argnames=("participant", "num_participants"))
def _eta_all(keys, rows, mean, conc, theta, nodes, *, participant, num_participants):
    one = partial(_eta_draws, participant=participant, num_participants=num_participants, nodes=nodes)
    return jax.vmap(one)(keys, rows, mean, conc, theta)


def habit_sbc(task=None, *, num_replications: int = 100, num_participants: int = 6, solo_sessions: int = 5,
              joint_sessions: int = 5, eps: float | None = None, fit_eps: float | None = None, fit_habits: str = "solo",
              robot=None, warmup: int = 150, draws: int = 200, thin: int = 2, max_tree_depth: int = 6,
              participant: int = 0, num_nodes: int = 64, seed: int = 0, bins: int = 10) -> SBCResult:
    """Simulation-based calibration of ``fit(..., model="habit")`` (hierarchical eta, eps-optimal).

    Args:
      task: an object task (default `recipe`).
      num_replications, num_participants, solo_sessions, joint_sessions: the simulated studies.
      eps: ``None`` (default): each replication's ``eps`` is drawn from its prior and
        inferred; a number: fixed, in the data and the fit.
      fit_eps: fix the fit's ``eps`` at this value whatever generated the data (a
        deliberately wrong model when it differs; default: as ``eps`` says).
      fit_habits: ``"solo"`` (the model's habits, from the solo sessions) or ``"uniform"``
        (every habit replaced by the uniform policy: a wrong model).
      robot: the joint sessions' robot (default: `simulate_study`'s random robot).
      warmup, draws, thin: one NUTS chain per replication; ranks are among ``draws // thin`` draws.
      max_tree_depth: NUTS's (numpyro's default is 10). Under ``vmap`` every iteration costs
        the deepest tree of the batch; depth 6 (63 steps) is far above what the three-site
        posterior needs after warmup (5-10 steps) and only caps early-warmup excursions
        (any depth leaves the posterior invariant).
      participant: whose ``eta`` is ranked.
      num_nodes: quadrature nodes of the integral over each ``eta_i`` (the fit pipeline's
        default is 128; 64 halves the cost: on these studies a participant's collapsed
        log-likelihood is within 1e-3 of a 512-node value for concentrations up to 100, the
        prior's 99.4% quantile, but 2.4 off at 1000, where 128 nodes are 0.16 off).
      seed: the seed of everything.
      bins: chi-square bins.

    Returns:
      `coadapt.inference.sbc.SBCResult` for ``eta_mean``, ``eta_concentration``, ``eps``
      (when the fit infers it) and ``eta[participant]``.

    Raises:
      coadapt.errors.InputError: a size below its minimum, ``participant`` outside the
        replication, ``eps``/``fit_eps`` outside [0, 1], an unknown ``fit_habits``.

    Example:
      >>> r = habit_sbc(num_replications=4, num_participants=3, solo_sessions=2, joint_sessions=2,
      ...               warmup=30, draws=20)  # doctest: +SKIP
      >>> sorted(r.ranks), r.num_draws  # doctest: +SKIP
      (['eps', 'eta[0]', 'eta_concentration', 'eta_mean'], 10)

    (Skipped as a doctest: simulating and compiling the vmapped sampler takes about a
    minute on two cores; ``tests/test_habit_sbc.py`` runs a call like it.)
    """
    from coadapt.tasks import get_task

    task = get_task("recipe") if task is None else task
    for name, value, low in (("num_replications", num_replications, 2), ("num_participants", num_participants, 1),
                             ("solo_sessions", solo_sessions, 0), ("joint_sessions", joint_sessions, 1),
                             ("warmup", warmup, 1), ("draws", draws, 1), ("thin", thin, 1),
                             ("max_tree_depth", max_tree_depth, 1), ("num_nodes", num_nodes, 8),
                             ("bins", bins, 2)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
            raise InputError(f"habit_sbc: {name}={value!r}: an integer >= {low} expected")
    if draws // thin < 1:
        raise InputError(f"habit_sbc: draws // thin = {draws // thin}: at least one ranked draw needed")
    if not 0 <= participant < num_participants:
        raise InputError(f"habit_sbc: participant={participant} outside 0..{num_participants - 1}")
    for name, value in (("eps", eps), ("fit_eps", fit_eps)):
        if value is not None and not 0.0 <= float(value) <= 1.0:
            raise InputError(f"habit_sbc: {name}={value!r} must lie in [0, 1]")
    if fit_habits not in FIT_HABITS:
        raise InputError(f"habit_sbc: fit_habits={fit_habits!r}: expected one of {', '.join(FIT_HABITS)}")
    fitted_eps = fit_eps if fit_eps is not None else eps

    key_prior, key_sim, key_fit, key_eta = jax.random.split(jax.random.PRNGKey(seed), 4)
    truth = prior_draws(key_prior, num_replications, num_participants, eps)
    study = habit.simulate_study(task, key_sim, truth["eta"].reshape(-1),
                                 eps=np.repeat(np.asarray(truth["eps"]), num_participants), solo_sessions=solo_sessions,
                                 joint_sessions=joint_sessions, robot=robot)
    rows = replication_rows(study.sessions, task, num_replications, num_participants, fit_habits)
    nodes = quadrature_nodes(int(num_nodes))
    post = _fit_all(jax.random.split(key_fit, num_replications), rows, nodes, num_participants=int(num_participants),
                    eps=None if fitted_eps is None else float(fitted_eps), warmup=int(warmup), draws=int(draws),
                    max_tree_depth=int(max_tree_depth))
    post = {name: v[:, ::thin] for name, v in post.items() if name in ("eta_mean", "eta_concentration", "eps")}
    theta = post["eps"] if fitted_eps is None else jnp.full(post["eta_mean"].shape, float(fitted_eps), jnp.float32)
    post[f"eta[{participant}]"] = _eta_all(jax.random.split(key_eta, num_replications), rows, post["eta_mean"],
                                           post["eta_concentration"], theta, nodes, participant=int(participant),
                                           num_participants=int(num_participants))
    true = {"eta_mean": truth["eta_mean"], "eta_concentration": truth["eta_concentration"],
            f"eta[{participant}]": truth["eta"][:, participant]}
    if fitted_eps is None:
        true["eps"] = truth["eps"]
    num_draws = int(post["eta_mean"].shape[1])
    rng = np.random.default_rng(seed)

    def rank(draws_, v):  # ties (eta draws at exactly 0 or 1) get a uniformly random rank among them
        draws_, v = np.asarray(draws_), np.asarray(v)
        below = (draws_ < v[:, None]).sum(1)
        tied = (draws_ == v[:, None]).sum(1)
        return below + rng.integers(0, tied + 1)

    ranks = {name: rank(post[name], v) for name, v in true.items()}
    tests = {name: uniformity(r, num_draws, bins, seed) for name, r in ranks.items()}
    return SBCResult(ranks, {n: np.asarray(v) for n, v in true.items()}, num_draws,
                     {n: t[0] for n, t in tests.items()}, {n: t[1] for n, t in tests.items()})
