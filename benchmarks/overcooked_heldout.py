"""Held-out log-likelihood of human-type models on the Overcooked human-human trials.

Per layout: fit on the train trials, score the test trials' people (nats per joint-action
token, mean over test participants; `coadapt.studies.overcooked`): one Markov chain, hard EM
with K chosen by BIC, and the Bayesian mixture with the same K (NUTS, chains started from
hard EM). Also times reading the data (unpickling and building the sessions).

Run: ``python benchmarks/overcooked_heldout.py [--layouts cramped_room random0] [--k-max 4]
[--warmup 400] [--samples 400] [--chains 2] [--concentration 1.0] [--target-accept 0.8] [--no-bayes]
[--json out.json]``
(needs ``pip install --no-deps overcooked-ai==1.1.0``, which ``make install`` does).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", nargs="+", default=None, help="default: every layout")
    parser.add_argument("--k-max", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warmup", type=int, default=400)
    parser.add_argument("--samples", type=int, default=400)
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--concentration", type=float, default=1.0, help="the Bayesian mixture's Dirichlet concentration")
    parser.add_argument("--target-accept", type=float, default=0.8, help="NUTS's target acceptance probability")
    parser.add_argument("--no-bayes", action="store_true", help="skip the Bayesian mixture (the slow part)")
    parser.add_argument("--json", default=None, help="also write the full result as JSON")
    args = parser.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

    from coadapt.cache import enable_compilation_cache
    from coadapt.studies.overcooked import format_table, heldout_comparison
    from coadapt.tasks.overcooked import LAYOUTS, load_trials, overcooked_sessions

    enable_compilation_cache()
    for split in ("train", "test"):
        t0 = time.perf_counter()
        trials = load_trials(split)
        t1 = time.perf_counter()
        sessions = overcooked_sessions(split, trials=trials)
        t2 = time.perf_counter()
        steps = sum(int(s.lengths.sum()) for s in sessions.values()) // 2
        print(f"{split}: unpickled {len(trials)} rows in {t1 - t0:.2f} s, {len(LAYOUTS)} layouts' sessions "
              f"({steps} steps x 2 players) in {t2 - t1:.2f} s", flush=True)

    started = time.perf_counter()
    result = heldout_comparison(args.layouts, k_max=args.k_max, seed=args.seed, bayes=not args.no_bayes,
                                quiet=False, num_warmup=args.warmup, num_samples=args.samples,
                                num_chains=args.chains, concentration=args.concentration,
                                target_accept=args.target_accept)
    print(f"\nheld-out log-likelihood, nats per token (test trials; {time.perf_counter() - started:.0f} s in all)\n")
    print(format_table(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
