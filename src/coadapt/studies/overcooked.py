"""Held-out comparison of human-type models on the Overcooked human-human trials (issue 8).

For each layout, the types are fitted on the **train** trials and scored on the **test**
trials, whose people are others (`coadapt.tasks.overcooked`): one participant per trial and
player, each with one session; the data are the joint action tokens ``h_0, r_0, h_1, r_1, ...``
(`coadapt.models.types_data.joint_counts`: the player's own action, then the partner's),
``V = 12`` tokens.

Models, each a mixture of first-order Markov chains over the tokens:

* **one type** -- a single chain, everyone's pooled counts plus the Dirichlet pseudo-count
  ``smoothing`` (`one_type_fit`: hard EM's ``K = 1`` fit);
* **hard EM** -- `coadapt.models.types_em.select_num_types`: hard EM for ``K = 1 .. k_max``,
  ``K`` chosen by BIC; scored with its weights, ``p(c) = sum_k w_k p(c | type k)``;
* **Bayesian mixture** -- the registered model ``types`` (`coadapt.models.types_mixture`)
  with the same ``K``, fitted by ``coadapt.inference.fit(..., model="types")`` (NUTS, chains
  started from hard EM), scored by its posterior predictive.

The held-out score of a test participant ``i`` with counts ``c_i`` and ``n_i`` tokens (every
token is scored: the first by the start distribution, the rest by the transitions) is

    score_i = log p(c_i | train) / n_i,   p(c_i | train) = mean_d sum_k w_k^d p(c_i | type k, draw d)

(nats per token; `posterior_predictive` over ``D`` draws, ``D = 1`` for the point fits);
the table reports the mean over a layout's test participants. Two tokens make one step, so
nats per step are twice these. A uniform guess over the six actions scores
``-log 6 = -1.792``.

Letters: D draws, C chains, P participants, K types, V tokens.
"""

from __future__ import annotations

import sys
import time

import numpy as np

HEADER = ("layout", "train P", "test P", "test tokens", "K (BIC)", "one type", "hard EM", "Bayesian mixture",
          "beat one type (EM, Bayes)", "R-hat", "ESS", "divergences", "seconds")


def token_counts(counts) -> np.ndarray:
    """``[P]`` tokens of each participant in `JointCounts`: start tokens plus transitions.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> token_counts(count_tokens([[0, 1, 1], [1, 0, 0]], [[1, 1, 1], [1, 1, 0]], [0, 1], 2, 2)).tolist()
      [3.0, 2.0]
    """
    return np.asarray(counts.start).sum(axis=1) + np.asarray(counts.transitions).sum(axis=(1, 2))


def posterior_predictive(log_likelihood) -> np.ndarray:
    """``[P]`` ``log mean_d exp(log_likelihood[d, p])``: the posterior predictive over ``D`` draws.

    ``logsumexp_d(log_likelihood[d]) - log D``, in float64.

    Example:
      >>> posterior_predictive(np.log([[0.2, 0.5], [0.4, 0.5]])).round(4).tolist()   # log .3, log .5
      [-1.204, -0.6931]
    """
    ll = np.asarray(log_likelihood, dtype=np.float64)
    top = ll.max(axis=0)
    return top + np.log(np.mean(np.exp(ll - top), axis=0))


def point_log_likelihood(counts, weights, start, transition) -> np.ndarray:
    """``[P]`` ``log sum_k weights[k] p(counts_p | type k)`` of one fitted mixture (a hard-EM fit).

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1]], [[True, True]], [0], 1, 2)
      >>> point_log_likelihood(c, [1.0], [[0.5, 0.5]], [[[0.5, 0.5], [0.5, 0.5]]]).round(4).tolist()   # log(.5 * .5)
      [-1.3863]
    """
    from coadapt.models.types_mixture import participant_log_likelihood

    draws = {"weights": np.asarray(weights)[None], "start": np.asarray(start)[None],
             "transition": np.asarray(transition)[None]}
    return np.asarray(participant_log_likelihood(counts, draws), dtype=np.float64)[0]


def one_type_fit(counts, smoothing: float = 0.1):
    """``(weights [1], start [1, V], transition [1, V, V])``: one chain, the pooled counts plus ``smoothing``.

    What `coadapt.models.types_em.hard_em` gives for ``K = 1`` (its M-step on everyone), without
    compiling it.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1, 1], [1, 1, 0]], [[1, 1, 1], [1, 1, 1]], [0, 1], 2, 2)
      >>> w, start, transition = one_type_fit(c, smoothing=0.0)
      >>> w.tolist(), start.tolist(), transition.tolist()
      ([1.0], [[0.5, 0.5]], [[[0.0, 1.0], [0.3333333333333333, 0.6666666666666666]]])
    """
    start = np.asarray(counts.start, np.float64).sum(axis=0) + smoothing
    transition = np.asarray(counts.transitions, np.float64).sum(axis=0) + smoothing
    rows = transition.sum(axis=-1, keepdims=True)
    transition = np.where(rows > 0, transition / np.where(rows > 0, rows, 1.0), 1.0 / transition.shape[-1])
    return np.ones(1), (start / start.sum())[None], transition[None]


def bayes_draws(sessions, task, num_types: int, *, seed: int = 0, num_warmup: int = 400, num_samples: int = 400,
                num_chains: int = 2, concentration: float = 1.0, target_accept: float = 0.8):
    """Posterior draws of the Bayesian mixture: ``coadapt.inference.fit(sessions, task, model="types")``.

    NUTS, every chain started near hard EM and the draws relabelled against it (the
    pipeline's ``types`` hooks). The convergence check here uses a label-invariant quantity,
    the summed log-likelihood of the fitted participants per draw, beside the pipeline's own
    verdict (``converged``: R-hat, ESS and divergences over every site, which a
    `coadapt.errors.ConvergenceWarning` also reports).

    Returns:
      ``(draws, diagnostics)``: ``weights [D, K]``, ``start [D, K, V]``, ``transition [D, K, V, V]``
      with ``D = num_chains * num_samples``; ``{"r_hat", "ess", "divergences", "converged"}``.
    """
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin

    from coadapt.inference import fit
    from coadapt.models.types_data import joint_counts
    from coadapt.models.types_mixture import SITES, participant_log_likelihood

    idata = fit(sessions, task, model="types", num_types=int(num_types), concentration=float(concentration),
                chains=num_chains, draws=num_samples, warmup=num_warmup, target_accept_prob=target_accept, seed=seed,
                progress=False, step_log_likelihood=False, prior_draws=0)
    post = idata.posterior
    draws = {k: np.asarray(post[k].values).reshape(-1, *post[k].shape[2:]) for k in SITES}
    total = np.asarray(participant_log_likelihood(joint_counts(sessions, task), draws)).sum(axis=1)
    total = total.reshape(num_chains, num_samples)
    diagnostics = {"r_hat": float(split_gelman_rubin(total)) if num_chains > 1 else float("nan"),
                   "ess": float(effective_sample_size(total)),
                   "divergences": int(np.asarray(idata.sample_stats["diverging"]).sum()),
                   "converged": bool(post.attrs.get("converged", False))}
    return draws, diagnostics


def heldout_layout(train, test, task, *, k_max: int = 4, seed: int = 0, restarts: int = 20,
                   smoothing: float = 0.1, bayes: bool = True, **nuts) -> dict:
    """One layout's held-out scores (module docstring) from its train and test `Sessions`.

    Args:
      train, test: `coadapt.logs.Sessions` of ``task``.
      task: the layout's `coadapt.tasks.Task`.
      k_max: the largest ``K`` hard EM tries.
      seed: seeds hard EM and NUTS.
      restarts: hard-EM restarts.
      smoothing: hard EM's Dirichlet pseudo-count.
      bayes: also sample the Bayesian mixture (the slow part).
      **nuts: `bayes_draws` options (``num_warmup``, ``num_samples``, ``num_chains``, ``concentration``,
        ``target_accept``).

    Returns:
      A dict: ``train_participants``, ``test_participants``, ``test_tokens``, ``num_types`` (BIC's
      ``K``), ``bic`` ``{K: value}``, the mean scores ``one_type``, ``hard_em``, ``bayes`` (nats per
      token; ``None`` without ``bayes``), ``per_participant`` ``{model: [P_test] scores}``,
      ``test_ids``, the NUTS ``diagnostics`` and ``seconds``.
    """
    from coadapt.models.types_data import joint_counts
    from coadapt.models.types_em import select_num_types
    from coadapt.models.types_mixture import participant_log_likelihood

    started = time.perf_counter()
    fit_counts, test_counts = joint_counts(train, task), joint_counts(test, task)
    tokens = token_counts(test_counts)
    best, criterion = select_num_types(fit_counts, k_max=k_max, seed=seed, restarts=restarts, smoothing=smoothing)
    scores = {"one_type": point_log_likelihood(test_counts, *one_type_fit(fit_counts, smoothing)) / tokens,
              "hard_em": point_log_likelihood(test_counts, best.weights, best.start, best.transition) / tokens}
    diagnostics = {}
    if bayes:
        draws, diagnostics = bayes_draws(train, task, best.num_types, seed=seed, **nuts)
        scores["bayes"] = posterior_predictive(participant_log_likelihood(test_counts, draws)) / tokens
    return {
        "train_participants": int(fit_counts.num_participants),
        "test_participants": int(test_counts.num_participants),
        "test_tokens": int(tokens.sum()),
        "num_types": int(best.num_types),
        "bic": {int(k): float(v) for k, v in criterion.items()},
        "one_type": float(np.mean(scores["one_type"])),
        "hard_em": float(np.mean(scores["hard_em"])),
        "bayes": float(np.mean(scores["bayes"])) if bayes else None,
        "per_participant": {k: v.tolist() for k, v in scores.items()},
        "test_ids": [str(p) for p in test.participant_ids],
        "diagnostics": diagnostics,
        "seconds": time.perf_counter() - started,
    }


def heldout_comparison(layouts=None, *, k_max: int = 4, seed: int = 0, bayes: bool = True, quiet: bool = True,
                       **options) -> dict:
    """Held-out scores of the three type models on every layout (module docstring).

    Reads the installed Overcooked trials (`coadapt.tasks.overcooked.overcooked_sessions`).

    Args:
      layouts: layout names (default: all of `coadapt.tasks.overcooked.LAYOUTS`).
      k_max, seed, bayes: see `heldout_layout`; ``**options`` go there too.
      quiet: no progress lines on stderr.

    Returns:
      ``{"layouts": {layout: heldout_layout(...)}, "settings": {...}}``; `format_table` renders it.
    """
    from coadapt.tasks import get_task
    from coadapt.tasks.overcooked import LAYOUTS, load_trials, overcooked_sessions, resolve_layout

    names = LAYOUTS if layouts is None else tuple(resolve_layout(name) for name in layouts)
    trials = {split: load_trials(split) for split in ("train", "test")}
    rows = {}
    for name in names:
        train, test = (overcooked_sessions(split, name, trials=trials[split])[name] for split in ("train", "test"))
        rows[name] = heldout_layout(train, test, get_task(f"overcooked-{name}"), k_max=k_max, seed=seed,
                                    bayes=bayes, **options)
        if not quiet:
            print(f"{name}: " + ", ".join(f"{k} {rows[name][k]}" for k in ("num_types", "one_type", "hard_em", "bayes")),
                  file=sys.stderr, flush=True)
    return {"layouts": rows, "settings": {"k_max": k_max, "seed": seed, "bayes": bayes, **options}}


def format_table(result: dict) -> str:
    """A Markdown table of `heldout_comparison`'s result: mean nats per token on the test trials.

    ``beat one type``: how many test participants score higher than under the one-type model.

    Example:
      >>> row = {"train_participants": 16, "test_participants": 2, "test_tokens": 4800, "num_types": 2,
      ...        "one_type": -1.05791, "hard_em": -1.0537, "bayes": None, "diagnostics": {}, "seconds": 3.0,
      ...        "per_participant": {"one_type": [-1.1, -1.0], "hard_em": [-1.0, -1.01]}}
      >>> print(format_table({"layouts": {"cramped_room": row}}).replace(" |", "|"))
      | layout| train P| test P| test tokens| K (BIC)| one type| hard EM| Bayesian mixture| beat one type (EM, Bayes)| R-hat| ESS| divergences| seconds|
      |---|---|---|---|---|---|---|---|---|---|---|---|---|
      | cramped_room| 16| 2| 4800| 2| -1.0579| -1.0537| -| 1/2, -| -| -| -| 3|
    """
    def number(value, digits=4):
        return "-" if value is None or value != value else f"{value:.{digits}f}"

    def wins(row, model):
        scores = row["per_participant"]
        if model not in scores:
            return "-"
        return f"{int(np.sum(np.asarray(scores[model]) > np.asarray(scores['one_type'])))}/{len(scores['one_type'])}"

    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    for name, row in result["layouts"].items():
        d = row.get("diagnostics") or {}
        cells = [name, row["train_participants"], row["test_participants"], row["test_tokens"], row["num_types"],
                 number(row["one_type"]), number(row["hard_em"]), number(row["bayes"]),
                 f"{wins(row, 'hard_em')}, {wins(row, 'bayes')}",
                 number(d.get("r_hat"), 3), number(d.get("ess"), 0), d.get("divergences", "-"),
                 number(row["seconds"], 0)]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)
