"""Type-assignment accuracy under leave-one-out: hard EM against the Bayesian mixture (thesis Sec. 5.7).

Two regimes: the thesis's (18 participants x 3 demonstrations, 5% deviations) and a hard one
(1 demonstration each, 20% deviations); ``--regime middle`` (2 demonstrations, 10%) only when
asked, for calibration; ``--regime custom --demonstrations D --deviation E`` any other. Prints one JSON object per regime with the accuracy of each method, the
K each chose per study, and the calibration table of the assigned type's probability, and the
thesis's figure beside them (``paper``). Each method's ``reliability`` adds to every bin of
``p`` (the assigned type's probability) the count right and a 95% Wilson interval for the
share right, so "of people given p near 0.8, about 80% are right" can be read with its
uncertainty; ``--table`` also prints it as text on stderr.

``--regime model`` instead simulates from the mixture's own prior (`coadapt.inference.sbc_types.types_reliability`:
``--studies`` replications of ``--participants`` people with one short sequence each) and bins
every pair's probability of sharing a type, label-free: calibration where the model is right.

Run: ``python benchmarks/types_accuracy.py [--studies 20] [--participants 18] [--method nuts|svi] [--regime thesis|middle|hard|both]
[--demonstrations D --deviation E]
[--fixed-k 2] [--methods hard-em bayes] [--chains 2 --draws 500 --warmup 500] [--svi-steps 1500] [--table]``.
"""

import argparse
import json
import math
import sys
import time

import numpy as np

from coadapt.studies.types import accuracy_study


def wilson(right: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial share ``right / n``."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = right / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def reliability(bins: list) -> list:
    """The calibration bins with ``right`` (count) and ``ci95`` (Wilson) added; ``inside``: the mean p in it."""
    out = []
    for b in bins:
        right = int(round(b["share_right"] * b["n"]))
        lo, hi = wilson(right, b["n"])
        out.append({**b, "right": right, "ci95": [round(lo, 4), round(hi, 4)], "inside": bool(lo <= b["mean_p"] <= hi)})
    return out


def table(name: str, method: str, rows: list) -> str:
    lines = [f"{name} - {method}: reliability of the assigned type's probability",
             f"  {'p bin':<13}{'n':>5}{'mean p':>9}{'right':>7}{'share':>8}   95% Wilson    mean p inside"]
    for r in rows:
        lo, hi = r["ci95"]
        lines.append(f"  [{r['p'][0]:.2f}, {r['p'][1]:.2f}){r['n']:>5}{r['mean_p']:>9.3f}{r['right']:>7}"
                     f"{r['share_right']:>8.3f}   [{lo:.3f}, {hi:.3f}]   {'yes' if r['inside'] else 'NO'}")
    return "\n".join(lines)


def model_reliability(args) -> int:
    """``--regime model``: pairs' probability of sharing a type against whether they do."""
    from coadapt.inference.sbc_types import types_reliability
    from coadapt.studies.types import calibration

    t0 = time.perf_counter()
    r = types_reliability(num_replications=args.studies, num_participants=args.participants, length=args.length,
                          warmup=args.warmup, draws=args.draws, seed=args.seed)
    p_assigned = np.maximum(r.p_same, 1 - r.p_same)  # the forecast "same" or "different", whichever is likelier
    right = (r.p_same > 0.5) == r.same
    rows = reliability(calibration(p_assigned, right))
    # pairs of one replication share its draws, so Wilson's intervals are too narrow: resample replications
    rng = np.random.default_rng(args.seed)
    per = p_assigned.reshape(args.studies, -1), right.reshape(args.studies, -1)
    boot = [calibration(per[0][idx].ravel(), per[1][idx].ravel())
            for idx in rng.integers(0, args.studies, (1000, args.studies))]
    for row in rows:
        shares = [b["share_right"] for one in boot for b in one if b["p"] == row["p"]]
        row["replication_bootstrap95"] = [round(float(v), 4) for v in np.quantile(shares, [0.025, 0.975])]
    brier = float(np.mean((r.p_same - r.same) ** 2))
    print(json.dumps({"regime": "model: the mixture's own prior", "replications": args.studies,
                      "participants": args.participants, "length": args.length, "pairs": int(r.p_same.size),
                      "divergences": int(r.divergences.sum()), "brier": round(brier, 4),
                      "seconds": round(time.perf_counter() - t0, 1), "reliability": rows}), flush=True)
    if args.table:
        boot_lines = "".join(f"\n  [{r['p'][0]:.2f}, {r['p'][1]:.2f}) replication bootstrap 95%: "
                             f"[{r['replication_bootstrap95'][0]:.3f}, {r['replication_bootstrap95'][1]:.3f}]" for r in rows)
        print(table("model", "bayes (nuts, pairs sharing a type)", rows) + boot_lines + f"\n  Brier {brier:.4f}\n",
              file=sys.stderr, flush=True)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--studies", type=int, default=20)
    parser.add_argument("--participants", type=int, default=18, help="per study")
    parser.add_argument("--method", choices=["nuts", "svi"], default="nuts", help="the Bayesian mixture's fit")
    parser.add_argument("--regime", choices=["thesis", "middle", "hard", "custom", "both", "model"], default="both")
    parser.add_argument("--demonstrations", type=int, default=1, help="--regime custom: per participant")
    parser.add_argument("--deviation", type=float, default=0.1, help="--regime custom: per-step deviation")
    parser.add_argument("--fixed-k", type=int, default=None, help="K for both methods (calibration where BIC/LOO pick 1)")
    parser.add_argument("--methods", nargs="+", choices=["hard-em", "bayes"], default=["hard-em", "bayes"])
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--draws", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=500)
    parser.add_argument("--svi-steps", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--table", action="store_true", help="also print the reliability tables on stderr")
    parser.add_argument("--length", type=int, default=8, help="--regime model: tokens per sequence")
    args = parser.parse_args(argv)
    if args.regime == "model":
        return model_reliability(args)
    if args.method == "nuts":
        fit_kwargs = dict(chains=args.chains, draws=args.draws, warmup=args.warmup)
    else:
        fit_kwargs = dict(method="svi", svi_steps=args.svi_steps, draws=1000)
    custom = (f"custom: {args.demonstrations} demonstration(s), {args.deviation:.0%} deviations",
              dict(num_demonstrations=args.demonstrations, deviation=args.deviation))
    for name, regime in (("thesis: 3 demonstrations, 5% deviations", dict(num_demonstrations=3, deviation=0.05)),
                         ("middle: 2 demonstrations, 10% deviations", dict(num_demonstrations=2, deviation=0.1)),
                         ("hard: 1 demonstration, 20% deviations", dict(num_demonstrations=1, deviation=0.2)), custom):
        kind = name.split(":")[0]
        if (args.regime == "both" and kind in ("middle", "custom")) or args.regime not in ("both", kind):
            continue
        t0 = time.perf_counter()
        ks = dict(k_min=args.fixed_k, k_max=args.fixed_k) if args.fixed_k else {}
        out = accuracy_study(args.studies, num_participants=args.participants, **regime, **ks, seed=args.seed, methods=tuple(args.methods), **fit_kwargs)
        for m, res in out.items():
            res["reliability"] = reliability(res["calibration"])
        # the thesis (Sec. 5.7): hard EM, leave-one-out, 18 real participants x 3 demonstrations
        paper = {"hard-em": {"accuracy": 0.965, "chosen_k": 2}} if regime["num_demonstrations"] == 3 else {}
        print(json.dumps({"regime": name, "participants": args.participants, "bayes_method": args.method, "fit": fit_kwargs, "fixed_k": args.fixed_k,
                          "seconds": round(time.perf_counter() - t0, 1), **out, "paper": paper}), flush=True)
        if args.table:
            for m, res in out.items():
                label = f"bayes ({args.method})" if m == "bayes" else m
                print(table(name, label, res["reliability"]) + f"\n  accuracy {res['accuracy']:.3f}\n",
                      file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
