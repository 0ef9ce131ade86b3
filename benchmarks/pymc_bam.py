"""BAM (bounded-memory adaptation) fitted with PyMC: the reference for `bench_process.py`.

A standalone script, independent of coadapt (it imports only pymc, numpy, pandas and
arviz), that fits the same model as ``coadapt fit bam LOGS.csv`` with its defaults:

* features: for each step, the (human mode, robot mode) pairs of the previous k = 3 steps
  of the same session; the mode of action cw is goal1 and of ccw goal2; m_h and m_r are
  the most frequent modes in that history, ties going to the most recent of the tied
  modes, and an empty history gives the preferred mode goal2;
* policy: P(a_h = a) = (1 - eps) (alpha_i [a = act(m_r)] + (1 - alpha_i) [a = act(m_h)]) + eps / 2;
* priors: alpha_i ~ Beta(mu kappa, (1 - mu) kappa), mu ~ Uniform(0, 1),
  kappa ~ LogNormal(log 5, 1.2), eps ~ Beta(1, 19);
* likelihood: one Bernoulli term per step (of the human pushing cw), i.e. the Categorical
  over the two actions given by the policy above;
* sampling: ``pm.sample(draws=1000, tune=1000, chains=4, cores=2)``, default NUTS.

The log is a table-carrying CSV with columns session, participant, step, state,
robot_action, human_action (actions "cw"/"ccw"), as ``coadapt simulate`` writes it.

Prints exactly one JSON line to stdout:
``{"seconds_in_process", "rhat_max", "ess_bulk_min", "alpha_mean_posterior" (first 5
participants, in sorted participant order), "divergences", "seconds_sampling"}``;
``seconds_in_process`` runs from the start of this script (before pymc is imported) to
the end of the diagnostics. Everything else PyMC says goes to stderr.

Run:  ``/work/pymc-venv/bin/python benchmarks/pymc_bam.py LOGS.csv [--seed 0]``
      ``/work/pymc-venv/bin/python benchmarks/pymc_bam.py --self-test``   (feature checks)
"""

from __future__ import annotations

import time

_T0 = time.perf_counter()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

MODES = ("goal1", "goal2")
ACTION_MODE = {"cw": 0, "ccw": 1}  # action -> mode index (cw -> goal1, ccw -> goal2)
MODE_ACTION = np.array([0, 1])  # act(mode): goal1 -> cw (0), goal2 -> ccw (1)
PREFERRED_MODE = 1  # goal2
K = 3


def dominant(history: np.ndarray, num_modes: int = 2, preferred: int = PREFERRED_MODE) -> np.ndarray:
    """Dominant mode of each row of ``history`` [N, k] (oldest first, -1 = empty slot).

    The most frequent mode; ties go to the most recent of the tied modes; a row with
    nothing in it gives ``preferred``.
    """
    n, k = history.shape
    hits = history[:, None, :] == np.arange(num_modes)[None, :, None]  # [N, M, k]
    count = hits.sum(axis=2)  # [N, M]
    last = np.where(hits, np.arange(k)[None, None, :], -1).max(axis=2)  # most recent slot, -1 if absent
    score = count * (k + 1) + last + 1  # count first, recency breaks ties
    return np.where(count.max(axis=1) > 0, score.argmax(axis=1), preferred)


def features(logs: pd.DataFrame, k: int = K) -> dict:
    """BAM's step features: act(m_h), act(m_r), the action taken, and the participant index.

    ``logs`` needs session, participant, step, robot_action, human_action; rows are put
    in (session, step) order first. Participants are numbered in sorted-id order.
    """
    logs = logs.sort_values(["session", "step"], kind="stable").reset_index(drop=True)
    for col in ("robot_action", "human_action"):
        bad = set(logs[col].unique()) - set(ACTION_MODE)
        if bad:
            raise ValueError(f"{col}: unknown actions {sorted(bad)} (expected cw/ccw)")
    human_mode = logs["human_action"].map(ACTION_MODE).to_numpy(np.int64)
    robot_mode = logs["robot_action"].map(ACTION_MODE).to_numpy(np.int64)
    position = logs.groupby("session", sort=False).cumcount().to_numpy()  # step index within the session
    n = len(logs)
    # history slot j (0 = oldest) of step t holds the pair of step t - (k - j), if in the session
    hist_h = np.full((n, k), -1, np.int64)
    hist_r = np.full((n, k), -1, np.int64)
    for j in range(k):
        lag = k - j
        ok = position >= lag
        idx = np.nonzero(ok)[0]
        hist_h[idx, j] = human_mode[idx - lag]
        hist_r[idx, j] = robot_mode[idx - lag]
    m_h = dominant(hist_h)
    m_r = dominant(hist_r)
    ids, participant = np.unique(logs["participant"].astype(str).to_numpy(), return_inverse=True)
    return {
        "human_mode_action": MODE_ACTION[m_h],
        "robot_mode_action": MODE_ACTION[m_r],
        "human_action": human_mode.copy(),  # action index: cw 0, ccw 1 (same numbering as the modes)
        "participant": participant.astype(np.int64),
        "participant_ids": ids,
    }


def prob_cw(alpha, eps, human_mode_action, robot_mode_action):
    """P(a_h = cw) under BAM; works on numpy arrays and on PyTensor tensors alike."""
    to_robot = 1.0 * (robot_mode_action == 0)
    to_own = 1.0 * (human_mode_action == 0)
    return (1.0 - eps) * (alpha * to_robot + (1.0 - alpha) * to_own) + eps / 2.0


def fit(f: dict, seed: int = 0):
    import pymc as pm

    num_participants = len(f["participant_ids"])
    is_cw = (f["human_action"] == 0).astype(np.int64)
    with pm.Model():
        mu = pm.Uniform("mu", 0.0, 1.0)
        kappa = pm.LogNormal("kappa", mu=np.log(5.0), sigma=1.2)
        eps = pm.Beta("eps", 1.0, 19.0)
        alpha = pm.Beta("alpha", alpha=mu * kappa, beta=(1.0 - mu) * kappa, shape=num_participants)
        p = prob_cw(alpha[f["participant"]], eps, f["human_mode_action"], f["robot_mode_action"])
        pm.Bernoulli("human_cw", p=p, observed=is_cw)
        t = time.perf_counter()
        idata = pm.sample(draws=1000, tune=1000, chains=4, cores=2, random_seed=seed, progressbar=False)
    return idata, time.perf_counter() - t


def self_test() -> None:
    # One participant, two sessions, rows deliberately out of order; k = 3.
    # Session a: (robot, human) = (cw, ccw) (cw, cw) (ccw, cw) (ccw, ccw) (cw, ccw) (cw, cw)
    #   step 0: empty history                          -> m_h goal2, m_r goal2
    #   step 1: h [goal2]           r [goal1]          -> m_h goal2, m_r goal1
    #   step 2: h [goal2 goal1]     r [goal1 goal1]    -> m_h goal1 (tie, most recent), m_r goal1
    #   step 3: h [g2 g1 g1]        r [g1 g1 g2]       -> m_h goal1, m_r goal1
    #   step 4: h [g1 g1 g2]        r [g1 g2 g2]       -> m_h goal1, m_r goal2 (oldest step dropped)
    #   step 5: h [g1 g2 g2]        r [g2 g2 g1]       -> m_h goal2, m_r goal2
    # Session b starts again from an empty history: (ccw, cw) then (cw, cw)
    #   step 0: -> goal2, goal2;  step 1: h [goal1] r [goal2] -> goal1, goal2
    rows = [("a", 0, "cw", "ccw"), ("a", 1, "cw", "cw"), ("a", 2, "ccw", "cw"), ("a", 3, "ccw", "ccw"),
            ("a", 4, "cw", "ccw"), ("a", 5, "cw", "cw"), ("b", 0, "ccw", "cw"), ("b", 1, "cw", "cw")]
    df = pd.DataFrame(rows, columns=["session", "step", "robot_action", "human_action"])
    df["participant"], df["state"] = "p1", 4
    f = features(df.iloc[::-1])  # reversed, so the sort is exercised
    cw, ccw = 0, 1
    assert f["human_mode_action"].tolist() == [ccw, ccw, cw, cw, cw, ccw, ccw, cw], f["human_mode_action"]
    assert f["robot_mode_action"].tolist() == [ccw, cw, cw, cw, ccw, ccw, ccw, ccw], f["robot_mode_action"]
    assert f["human_action"].tolist() == [ccw, cw, cw, ccw, ccw, cw, cw, cw]
    # coadapt's docstring example, k = 1: robot cw cw cw, human ccw ccw cw -> act(m_r) = [ccw, cw, cw]
    df1 = pd.DataFrame({"session": "s", "participant": "p", "step": [0, 1, 2], "state": 4,
                        "robot_action": ["cw"] * 3, "human_action": ["ccw", "ccw", "cw"]})
    f1 = features(df1, k=1)
    assert f1["robot_mode_action"].tolist() == [ccw, cw, cw] and f1["human_mode_action"].tolist() == [ccw, ccw, ccw]
    # three-way tie impossible with two modes, but ties with k = 2: [g1, g2] -> g2 (most recent)
    assert dominant(np.array([[0, 1], [1, 0], [-1, -1], [-1, 0]])).tolist() == [1, 0, 1, 0]
    # participants numbered in sorted-id order
    df2 = pd.DataFrame({"session": ["x", "y"], "participant": ["p2", "p1"], "step": [0, 0], "state": 4,
                        "robot_action": "cw", "human_action": "cw"})
    assert features(df2)["participant"].tolist() == [1, 0]
    # the policy: alpha 0.25, eps 0.1, human prefers ccw, robot cw -> P(cw) = 0.9 * 0.25 + 0.05 = 0.275
    assert abs(prob_cw(0.25, 0.1, ccw, cw) - 0.275) < 1e-12
    assert abs(prob_cw(0.25, 0.1, cw, cw) - 0.95) < 1e-12 and abs(prob_cw(0.25, 0.1, ccw, ccw) - 0.05) < 1e-12
    print("self-test passed", file=sys.stderr)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="?", help="table-carrying session log, CSV")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--self-test", action="store_true", help="check the features on hand examples and exit")
    args = parser.parse_args(argv)
    if args.self_test:
        self_test()
        return 0
    if not args.logs:
        parser.error("give a log file, or --self-test")

    # Keep stdout for the one JSON line: anything else (PyMC, PyTensor, compilers, the
    # worker processes) writes to what it thinks is stdout but lands on stderr.
    sys.stdout.flush()
    real_stdout = os.dup(1)
    os.dup2(2, 1)

    import arviz as az

    logs = pd.read_csv(args.logs, dtype={"session": str, "participant": str})
    f = features(logs)
    idata, seconds_sampling = fit(f, seed=args.seed)
    post = idata.posterior
    rhat = az.rhat(post)
    ess = az.ess(post, method="bulk")
    result = {
        "seconds_in_process": round(time.perf_counter() - _T0, 2),
        "rhat_max": round(float(max(rhat[v].max() for v in rhat.data_vars)), 4),
        "ess_bulk_min": round(float(min(ess[v].min() for v in ess.data_vars)), 1),
        "alpha_mean_posterior": [round(float(a), 4) for a in post["alpha"].mean(("chain", "draw")).values[:5]],
        "divergences": int(idata.sample_stats["diverging"].sum()),
        "seconds_sampling": round(seconds_sampling, 2),
    }
    sys.stderr.flush()
    os.dup2(real_stdout, 1)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
