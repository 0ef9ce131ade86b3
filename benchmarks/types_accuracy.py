"""Type-assignment accuracy under leave-one-out: hard EM against the Bayesian mixture (thesis Sec. 5.7).

Two regimes: the thesis's (18 participants x 3 demonstrations, 5% deviations) and a hard one
(1 demonstration each, 20% deviations); ``--regime middle`` (2 demonstrations, 10%) only when asked, for calibration. Prints one JSON object per regime with the accuracy of
each method, the K each chose per study, and the calibration table of the assigned type's
probability, and the thesis's figure beside them (``paper``). Run: ``python benchmarks/types_accuracy.py [--studies 20] [--method nuts|svi]``.
"""

import argparse
import json
import time

from coadapt.studies.types import accuracy_study

parser = argparse.ArgumentParser()
parser.add_argument("--studies", type=int, default=20)
parser.add_argument("--method", choices=["nuts", "svi"], default="nuts")
parser.add_argument("--regime", choices=["thesis", "middle", "hard", "both"], default="both")
parser.add_argument("--fixed-k", type=int, default=None, help="K for both methods (calibration where BIC/LOO pick 1)")
args = parser.parse_args()
fit_kwargs = dict(chains=2, draws=500, warmup=500) if args.method == "nuts" else dict(method="svi", svi_steps=1500, draws=1000)
for name, regime in (("thesis: 3 demonstrations, 5% deviations", dict(num_demonstrations=3, deviation=0.05)),
                     ("middle: 2 demonstrations, 10% deviations", dict(num_demonstrations=2, deviation=0.1)),
                     ("hard: 1 demonstration, 20% deviations", dict(num_demonstrations=1, deviation=0.2))):
    if (args.regime == "both" and name.startswith("middle")) or args.regime not in ("both", name.split(":")[0]):
        continue
    t0 = time.perf_counter()
    ks = dict(k_min=args.fixed_k, k_max=args.fixed_k) if args.fixed_k else {}
    out = accuracy_study(args.studies, **regime, **ks, **fit_kwargs)
    # the thesis (Sec. 5.7): hard EM, leave-one-out, 18 real participants x 3 demonstrations
    paper = {"hard-em": {"accuracy": 0.965, "chosen_k": 2}} if regime["num_demonstrations"] == 3 else {}
    print(json.dumps({"regime": name, "bayes_method": args.method, "fixed_k": args.fixed_k, "seconds": round(time.perf_counter() - t0, 1), **out,
                      "paper": paper}))
