"""Benchmark: does a large BAM fit agree with fits on random subsets of its participants?

Issue 13 asks that the shared parameters of a 100,000-participant fit agree with those
of a fit on a random 10,000-participant subset "within their posterior sd". One subset
cannot show that: for nested data the subset's posterior mean differs from the whole's by
about ``sqrt(sd_sub**2 - sd_full**2)`` (0.95 of the subset's sd at 10,000 of 100,000) from
sampling alone, so a correct model lands within one subset sd about 70% of the time per
parameter. This script fits ``--subsets`` independent random subsets (seeds 0, 1, ...) in
one process with `coadapt.inference.fit`'s defaults and prints, per shared parameter,
every subset's difference from the whole fit in the subset's posterior sds, their mean and
sd, and how many lie within 1 and 2 sds. Under a correct model the differences are centred
on 0 with sd about 0.95.

Run: ``python benchmarks/subset_agreement.py LOGS.parquet WHOLE.nc [--subsets 10] [--size 10000]``
where WHOLE.nc is ``coadapt fit bam LOGS.parquet --out WHOLE.nc`` with its defaults.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

SHARED = ("alpha_mean", "alpha_concentration", "eps")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs")
    parser.add_argument("whole")
    parser.add_argument("--subsets", type=int, default=10)
    parser.add_argument("--size", type=int, default=10_000)
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore", category=FutureWarning)
    import arviz as az
    import numpy as np

    from coadapt.inference import fit
    from coadapt.logs import read_logs, take_participants
    from coadapt.tasks import get_task

    whole = az.from_netcdf(args.whole)
    full = {k: (float(whole.posterior[k].mean()), float(whole.posterior[k].std())) for k in SHARED}
    task = get_task(whole.posterior.attrs.get("task", "table-carrying"))
    sessions = read_logs(args.logs, task)
    print(f"whole fit: {sessions.num_participants:,} participants; "
          + ", ".join(f"{k} {m:.5f} +/- {s:.5f}" for k, (m, s) in full.items()), flush=True)
    z = {k: [] for k in SHARED}
    for seed in range(args.subsets):
        people = np.random.default_rng(seed).choice(sessions.num_participants, size=args.size, replace=False)
        t0 = time.perf_counter()
        post = fit(take_participants(sessions, np.sort(people)), task, progress=False, seed=seed, prior_draws=0)
        line = []
        for k in SHARED:
            m, s = float(post.posterior[k].mean()), float(post.posterior[k].std())
            z[k].append((full[k][0] - m) / s)
            line.append(f"{k} {m:.5f} +/- {s:.5f} ({z[k][-1]:+.2f} sd)")
        print(f"subset {seed}: {time.perf_counter() - t0:.0f} s; " + "; ".join(line), flush=True)
    print(f"\nwhole minus subset, in the subset's posterior sds ({args.subsets} subsets of {args.size:,}):")
    print("| parameter | mean | sd | within 1 sd | within 2 sd | per subset |")
    print("|---|---|---|---|---|---|")
    for k in SHARED:
        v = np.asarray(z[k])
        print(f"| {k} | {v.mean():+.2f} | {v.std(ddof=1):.2f} | {int((abs(v) <= 1).sum())} of {len(v)} | "
              f"{int((abs(v) <= 2).sum())} of {len(v)} | {', '.join(f'{x:+.2f}' for x in v)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
