"""How well are people assigned to their type? Simulated place-and-drill studies (thesis Sec. 5.7).

Each study simulates participants of the two types (`coadapt.tasks.simulate_demonstrations`),
then assigns every participant to a type *without their own data* (leave-one-out):

* **hard EM** (the papers' method): refitted on the other participants for each one left
  out, K by BIC; the left-out participant's type probabilities are thesis Eq. 5.1 at the
  refitted point estimates (`types_em.type_probabilities`);
* **the Bayesian mixture** (``fit types``, K by PSIS-LOO over 1..k_max): one fit on all
  participants. Its PSIS-LOO type posterior is the posterior mean of ``type_probs``:
  importance sampling the full-data draws by ``1 / p(y_i | theta)`` (to leave ``y_i`` out)
  and then by ``p(y_i | theta)`` (to condition on ``y_i`` as a new user,
  `types_mixture.new_user_types`) cancels exactly, leaving the plain average of
  ``p(type | y_i, theta_d)``.

A fitted type is named after the true type of most of the *other* participants it holds;
a participant is right when their most probable type is named their own type.
Calibration pools ``(max_k p_ik, right)`` over studies and bins it.
"""

from __future__ import annotations

import warnings

import jax
import numpy as np

from coadapt.errors import ConvergenceWarning, CriterionWarning
from coadapt.inference import fit_selected
from coadapt.models import types_em
from coadapt.models.types_data import JointCounts, joint_counts, take_rows
from coadapt.models.types_mixture import collapsed_log_joint
from coadapt.tasks import get_task, simulate_demonstrations



def _named(probs, truth, me):
    """Is participant ``me`` right? Types named by the majority truth of the others assigned to them."""
    assigned = np.argmax(probs, axis=1)
    others = np.arange(len(truth)) != me
    k = assigned[me]
    members = truth[others & (assigned == k)]
    if len(members) == 0:  # a type of one: named after the type the others lack most
        name = int(np.argmin(np.bincount(truth[others], minlength=2)))
    else:
        name = int(np.bincount(members, minlength=2).argmax())
    return name == truth[me]


def hard_em_loo(counts: JointCounts, truth, *, k_max: int = 3, k_min: int = 1, seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray, list]:
    """Leave-one-out hard EM, K by BIC over ``k_min .. k_max``: ``(right [P] bool, p_max [P], chosen K per fold)``."""
    num_p = counts.num_participants
    right, p_max, ks = np.zeros(num_p, bool), np.zeros(num_p), []
    for i in range(num_p):
        rest = np.flatnonzero(np.arange(num_p) != i)
        train = take_rows(counts, rest)
        result, _ = types_em.select_num_types(train, k_max, k_min=k_min, seed=seed + i)
        ks.append(int(result.num_nonempty))
        q_train = np.asarray(types_em.type_probabilities(train, result))
        q_me = np.asarray(types_em.type_probabilities(take_rows(counts, [i]), result))[0]
        probs = np.insert(q_train, i, q_me, axis=0)
        right[i] = _named(probs, np.asarray(truth), i)
        p_max[i] = q_me.max()
    return right, p_max, ks


def bayes_loo(sessions, task, truth, *, k_max: int = 3, k_min: int = 1, seed: int = 0,
              **fit_kwargs) -> tuple[np.ndarray, np.ndarray, int, float | None]:
    """PSIS-LOO type assignment by the Bayesian mixture, K over ``k_min .. k_max``.

    Returns ``(right [P], p_max [P], chosen K, split_log_odds)`` (see `split_log_odds`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (ConvergenceWarning, CriterionWarning))
        sel = fit_selected(sessions, task, "types", values=range(k_min, k_max + 1), seed=seed, progress=False,
                           **fit_kwargs)
    probs = sel.best.posterior["type_probs"].mean(("chain", "draw")).values
    truth = np.asarray(truth)
    right = np.array([_named(probs, truth, i) for i in range(len(truth))])
    return right, probs.max(axis=1), int(sel.chosen), split_log_odds(joint_counts(sessions, task), probs, truth)


def split_log_odds(counts: JointCounts, probs, truth) -> float | None:
    """How much more probable the model finds the fitted split than the true types: ``log p(y, z_fit) - log p(y, z_true)``.

    Both by `types_mixture.collapsed_log_joint` (the parameters integrated out exactly, the
    fit's default Dirichlet(1) priors) at the fitted K, ``z_fit`` each participant's most
    probable type. Positive: the model itself prefers the fitted split, so no better sampler
    would recover the true types (the data are not the model's: hole orders, deviations);
    negative: the fit missed a better split. ``None`` when one type was chosen.
    """
    probs = np.asarray(probs)
    k = probs.shape[1]
    if k < 2:
        return None
    fitted = probs.argmax(axis=1)
    both = collapsed_log_joint(counts, np.stack([fitted, np.asarray(truth) % k]), k)
    return float(both[0] - both[1])


def calibration(p_max, right, bins=(0.5, 0.6, 0.7, 0.8, 0.9, 0.99, 1.0001)) -> list:
    """``[{"p": (lo, hi), "n", "mean_p", "share_right"}]`` per bin of the assigned type's probability."""
    p_max, right = np.asarray(p_max), np.asarray(right, float)
    out = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = (p_max >= lo) & (p_max < hi)
        if sel.any():
            out.append({"p": (float(lo), float(min(hi, 1.0))), "n": int(sel.sum()), "mean_p": float(p_max[sel].mean()),
                        "share_right": float(right[sel].mean())})
    return out


def accuracy_study(num_studies: int = 20, *, num_participants: int = 18, num_demonstrations: int = 3,
                   deviation: float = 0.05, k_max: int = 3, k_min: int = 1, seed: int = 0,
                   methods=("hard-em", "bayes"), **fit_kwargs) -> dict:
    """Assignment accuracy of hard EM and the Bayesian mixture over simulated studies.

    Types are drawn per participant with probability 1/2 each; hole orders at random per
    demonstration. Both methods choose K in ``k_min .. k_max`` (``k_min = k_max = 2`` fixes
    it: where the criterion picks one type, every probability is 1 and calibration says nothing).

    Returns:
      ``{method: {"accuracy": share right over all participants, "per_study": [...],
      "chosen_k": [...], "calibration": [...]}}``; the Bayesian mixture's also has
      ``"split_log_odds"`` per study (`split_log_odds`).

    Example:
      >>> out = accuracy_study(1, methods=("hard-em",))
      >>> out["hard-em"]["accuracy"], out["hard-em"]["chosen_k"]
      (1.0, [2])
    """
    task = get_task("place-and-drill")
    results = {m: {"right": [], "p_max": [], "per_study": [], "chosen_k": []} for m in methods}
    for s in range(num_studies):
        key_types, key_sim = jax.random.split(jax.random.PRNGKey(seed + 1000 * s))
        types = np.asarray(jax.random.bernoulli(key_types, 0.5, (num_participants,))).astype(int)
        if types.min() == types.max():  # both types in every study, as in the thesis's data
            types[0] = 1 - types[0]
        logs, truth = simulate_demonstrations(task, types, key_sim, num_demonstrations, deviation=deviation)
        for m in methods:
            if m == "hard-em":
                right, p_max, ks = hard_em_loo(joint_counts(logs, task), truth.type, k_max=k_max, k_min=k_min,
                                               seed=seed + s)
                chosen = int(np.bincount(ks).argmax())
            else:
                right, p_max, chosen, odds = bayes_loo(logs, task, truth.type, k_max=k_max, k_min=k_min,
                                                       seed=seed + s, **fit_kwargs)
                results[m].setdefault("split_log_odds", []).append(odds)
            r = results[m]
            r["right"].extend(right.tolist())
            r["p_max"].extend(p_max.tolist())
            r["per_study"].append(float(np.mean(right)))
            r["chosen_k"].append(chosen)
    return {m: {"accuracy": float(np.mean(r["right"])), "per_study": r["per_study"], "chosen_k": r["chosen_k"],
                "calibration": calibration(r["p_max"], r["right"]),
                **({"split_log_odds": r["split_log_odds"]} if "split_log_odds" in r else {})}
            for m, r in results.items()}
