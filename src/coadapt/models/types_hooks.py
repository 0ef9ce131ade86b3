"""Human types in the shared fit pipeline: the Bayesian mixture of Markov chains as ``"types"``.

`coadapt.inference.fit(sessions, task, model="types", num_types=K)` samples
`coadapt.models.types_mixture.mixture_model` on the participants' joint-action token counts,
with these hooks:

* ``init``: every NUTS chain starts from the hard-EM split moved on by collapsed Gibbs
  sampling, at parameters drawn given the split it reached (`types_mixture.initial_params`;
  from random starts chains stall in a one-type mode, and from EM's own split they never
  weigh the splits the posterior prefers); SVI starts its guide at the first chain's point;
* ``complete``: label switching is undone (`types_mixture.relabel` against the hard-EM fit,
  whose types are ordered by decreasing size, on the participants' type probabilities), and
  ``type_probs [participant, type]`` is added: each draw's ``p(type | participant's data)``;
* ``log_likelihood``: each participant's demonstrations given a draw, the type summed out
  (the registry's contract, so PSIS-LOO leaves one person out).

``fit(..., shard=True)`` (``coadapt fit types --shard``) splits the participants' counts
over the JAX devices for the sampler only, padded with participants without counts up to a
multiple of the device count: such a participant adds ``log sum_k w_k = 0`` to the
log-density (and nothing to its gradient), so the posterior is unchanged, and XLA sums the
devices' participants. The hooks above run on the host's unpadded counts (hard EM is numpy),
so every participant-indexed output has the real participants (``shard_pad``,
`coadapt.models.registry.HumanModel`).

``fit_selected(..., model="types", over="num_types", values=range(1, k_max + 1))`` in
`coadapt.inference` fits every K and keeps one by PSIS-LOO (see there); ``coadapt fit types
--k-max 6`` does that.

Letters: D draws, P participants, K types, V tokens.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from coadapt.models import types_em, types_mixture as mixture
from coadapt.models.registry import HumanModel, Option
from coadapt.models.types_data import JointCounts, joint_counts, token_labels
from coadapt.models.types_policy import human_probs


def _positive_int(v):
    return None if isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1 else "an integer >= 1 expected"


def _positive(v):
    return None if isinstance(v, (int, float, np.number)) and v > 0 else "a positive number expected"


class TypesData(NamedTuple):
    """The data of the types model: the token counts and which type slots are in use.

    Attributes:
      counts: `JointCounts`.
      active: bool ``[C]``, the first ``num_types`` true (see `types_mixture.mixture_model`).
    """

    counts: JointCounts
    active: np.ndarray


def _slots(v):
    return None if isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 0 else "an integer >= 0 expected"


OPTIONS = (
    Option("num_types", 2, "number of human types K (coadapt fit types chooses it with --k-max)", parse=int,
           check=_positive_int, model=False),
    Option("type_slots", 0, "type slots of the sampled model (0: K); fits of every K up to it share one compiled "
           "sampler", parse=int, check=_slots, cli=False, model=False),
    Option("concentration", 1.0, "symmetric Dirichlet concentration of every start distribution and transition row",
           parse=float, check=_positive),
    Option("weight_concentration", 1.0, "symmetric Dirichlet concentration of the type weights", parse=float,
           check=_positive),
)


def features(sessions, task, *, num_types=2, type_slots=0, **_) -> TypesData:
    """The participants' start and transition token counts (`types_data.joint_counts`) and the active slots."""
    from coadapt.errors import InputError

    slots = int(type_slots) or int(num_types)
    if slots < num_types:
        raise InputError(f"types: type_slots={type_slots} is fewer than num_types={num_types}")
    return TypesData(joint_counts(sessions, task), np.arange(slots) < int(num_types))


def model(data: TypesData, *, concentration=1.0, weight_concentration=1.0):
    mixture.mixture_model(data.counts, active=data.active, concentration=concentration,
                          weight_concentration=weight_concentration)


GIBBS_MOVES = 100_000
"""The starting points' collapsed Gibbs sweeps stop at this many participant moves (all chains
move together): 100 sweeps up to 1,000 participants, at least one. With many participants
the split is settled after a few sweeps, and each move is one sequential NumPy step (about
50 microseconds)."""


def init(seed, data: TypesData, num_chains: int, *, num_types=2, concentration=1.0, weight_concentration=1.0,
         **_) -> dict:
    """Unconstrained starting points ``[C, ...]`` per site: hard EM, then collapsed Gibbs (`types_mixture.initial_params`)."""
    sweeps = max(1, min(100, GIBBS_MOVES // max(data.counts.num_participants, 1)))
    return mixture.initial_params(data.counts, int(num_types), int(num_chains), seed=int(seed),
                                  slots=len(data.active), sweeps=sweeps, concentration=float(concentration),
                                  weight_concentration=float(weight_concentration))


def log_likelihood(data: TypesData, draws: dict, **_):
    return mixture.participant_log_likelihood(data.counts, draws)


def prior(key, data: TypesData, num_draws: int, *, num_types=2, concentration=1.0, weight_concentration=1.0, **_):
    """Prior draws of ``weights [D, K]``, ``start [D, K, V]`` and ``transition [D, K, V, V]``.

    Plain Dirichlet draws by NumPy, seeded from ``key``: numpyro's ``Predictive`` of the model
    took about 3 s at every fit for what is one line of sampling. With type slots, the
    active ones' renormalised weights are ``Dirichlet(weight_concentration 1_K)`` (the
    aggregation property), so ``K`` types are drawn directly.
    """
    k, v, n = int(num_types), data.counts.num_tokens, int(num_draws)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).astype(np.uint32).tolist())
    return {"weights": rng.dirichlet(np.full(k, float(weight_concentration)), n).astype(np.float32),
            "start": rng.dirichlet(np.full(v, float(concentration)), (n, k)).astype(np.float32),
            "transition": rng.dirichlet(np.full(v, float(concentration)), (n, k, v)).astype(np.float32)}


def complete(key, data: TypesData, draws: dict, num_draws: int, *, num_types=2, **_) -> dict:
    """Cut the draws to the active types, undo label switching against hard EM, add ``type_probs [D, P, K]``."""
    counts = data.counts
    draws = mixture.active_draws(draws, int(num_types))
    # a fixed seed: the fit pipeline calls this once per block of draws, and every block must
    # be relabelled against the same reference
    em = types_em.hard_em(counts, int(num_types), seed=0)
    reference = {"weights": em.weights, "start": em.start, "transition": em.transition}
    out = mixture.relabel(draws, reference, counts=counts)
    out["type_probs"] = mixture.type_probabilities(counts, out)
    return out


def describe(data: TypesData, sessions, task, *, num_types=2, concentration=1.0, weight_concentration=1.0,
             **_) -> dict:
    counts = data.counts
    labels = np.asarray(token_labels(task), str)
    dims3 = ["type", "token", "next_token"]
    return {
        "observed": {"start_counts": np.asarray(counts.start), "transition_counts": np.asarray(counts.transitions)},
        "constant": {"sequences": np.asarray(counts.sequences)},
        "coords": {"type": np.arange(int(num_types)), "token": labels, "next_token": labels},
        "dims": {"weights": ["type"], "start": ["type", "token"], "transition": dims3,
                 "type_probs": ["participant", "type"], "start_counts": ["participant", "token"],
                 "transition_counts": ["participant", "token", "next_token"], "sequences": ["participant"]},
        "attrs": {"num_types": int(num_types), "concentration": float(concentration),
                  "weight_concentration": float(weight_concentration), "task": task.name,
                  "label_switching": "relabelled against the hard-EM fit (types by decreasing size)"},
    }


def summarize(idata) -> dict:
    """SPEC 5's summary: ``{"n_types", "participants": {id: {"type", "probs"}}, "criterion": {K: elpd_loo}}``.

    ``probs`` is the posterior mean of ``type_probs`` (relabelled draws), ``type`` its
    argmax; ``criterion`` holds PSIS-LOO's ``elpd_loo`` of every K tried (higher is better),
    from the attrs `coadapt.inference.fit_selected` stores.
    """
    probs = idata.posterior["type_probs"].mean(("chain", "draw")).values  # [P, K]
    ids = idata.posterior["participant"].values.astype(str)
    attrs = idata.posterior.attrs
    keys, values = np.atleast_1d(attrs.get("criterion_keys", [])), np.atleast_1d(attrs.get("criterion_values", []))
    return {
        "n_types": int(probs.shape[1]),
        "participants": {pid: {"type": int(np.argmax(p)), "probs": [float(v) for v in p]} for pid, p in zip(ids, probs)},
        "criterion": {str(int(k)): float(v) for k, v in zip(keys, values)},
    }


TYPES = HumanModel(
    name="types",
    description="human types: a Bayesian mixture of Markov chains over the joint action sequence",
    action_probs=human_probs,
    features=features,
    numpyro_model=model,
    log_likelihood=log_likelihood,
    participant_sites=(),
    participant_values=lambda opts: int(opts.get("num_types", 2)),
    options=OPTIONS,
    complete=complete,
    prior=prior,
    describe=describe,
    init=init,
    observation="demonstrations",
    select=("num_types", "k_max", 6, "type_slots"),
    summarize=summarize,
    headline=("weights", "type_probs"),
    # the participant axis: zero-count participants pad it for the sampler (see the module docstring)
    sharded_fields=("counts.start", "counts.transitions", "counts.sequences"),
    shard_pad=True,
)
