"""Benchmark: fitting BAM to 100, 1,000 and 10,000 participants, and the belief update.

Simulates participants x 3 sessions x 25 steps of table carrying against the Fixed robot
(alpha ~ Beta(2, 3), eps = 0.05, k = 3) and times, end to end (features, sampling,
Rao-Blackwellised alpha draws, log-likelihood, InferenceData; compilation included):

* `fit` with NUTS, 4 chains x 1000 draws after 1000 warmup (the default collapsed model),
  with R-hat max and bulk ESS min over every posterior variable (all participants'
  alphas included) and the number of divergences;
* the same `fit` again in the same process (seed 2): the compiled sampler is reused;
* `fit` with SVI (3000 steps, 4000 draws from the guide);
* the straightforward model (explicit alpha_i, one likelihood term per step,
  ``collapse=False``) at 1,000 participants, in the same run, as the reference;
* the per-step latency of the jitted `bam.belief_update`;
* ``--process``: the whole ``coadapt fit bam`` process, with a fresh and with a populated
  compilation cache, beside the same model in PyMC (`bench_process.py`, which needs a
  PyMC environment; see its docstring).

* ``--scale 100000 1000000``: whole ``coadapt fit bam`` processes on simulated logs of
  that many participants x 3 sessions, with their defaults (the output plan, thinning and
  the streamed write of `coadapt.inference.output`): wall time, peak resident memory
  (``getrusage`` of the child), R-hat max and bulk / tail ESS min over every parameter
  (the ``--summary`` JSON), or the refusal and how long it took; and, in the same run,
  the same model on a random 10,000-participant subset as the reference: its time, and
  the shared parameters of both fits side by side (difference in posterior sds).

Run: ``python benchmarks/bench_fit.py [--sizes 100 1000 10000] [--devices 4] [--json out.json]``;
``python benchmarks/bench_fit.py --scale 100000 1000000`` for the scale runs only.
``--devices`` sets XLA's host device count before JAX starts, so NUTS runs its chains in
parallel (``chain_method="parallel"``); ``--devices 1`` runs them vectorised.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    parser.add_argument("--devices", type=int, default=4)
    parser.add_argument("--reference-size", type=int, default=1000, help="0 skips the uncollapsed reference")
    parser.add_argument("--no-svi", action="store_true")
    parser.add_argument("--json", default=None)
    parser.add_argument("--process", action="store_true", help="also time whole processes (bench_process.py)")
    parser.add_argument("--scale", type=int, nargs="*", default=None,
                        help="whole coadapt fit processes at these sizes (e.g. 100000 1000000), then stop")
    parser.add_argument("--workdir", default=None, help="where --scale keeps its simulated logs (default: a temp dir)")
    args = parser.parse_args(argv)
    if args.scale is not None:
        return scale(args.scale or [100_000, 1_000_000], args.workdir, args.json)
    if args.devices > 1:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}").strip()
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

    import warnings

    warnings.filterwarnings("ignore", category=FutureWarning)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from coadapt.inference import chain_method, diagnostics, fit
    from coadapt.models import bam
    from coadapt.robots import fixed_robot
    from coadapt.tasks import simulate, table_carrying

    task = table_carrying(max_steps=25)
    key = jax.random.PRNGKey(0)
    n_max = max(args.sizes + [args.reference_size])
    alpha = jax.random.beta(key, 2.0, 3.0, (n_max,))
    logs_all, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), bam.Params.create(alpha, 0.05), key, 3, 25)

    def subset(n):
        from coadapt.logs import sessions_from_arrays

        keep = logs_all.participant < n
        return sessions_from_arrays(logs_all.state[keep], logs_all.robot_action[keep], logs_all.human_action[keep],
                                    logs_all.mask[keep], logs_all.participant[keep], task)

    print(f"jax {jax.__version__}, {jax.local_device_count()} devices ({os.cpu_count()} CPUs), "
          f"chains run {chain_method(4)}", file=sys.stderr)
    rows = []

    def record(label, n, method, seconds, post):
        d = diagnostics(post)
        rhat = max(v for v in d["rhat_max"].values()) if method != "svi" else float("nan")
        ess = min(d["ess_bulk_min"].values())
        truth = np.asarray(alpha[:n])
        err = float(np.mean(np.abs(post.posterior["alpha"].mean(("chain", "draw")).values - truth)))
        row = {"model": label, "participants": n, "method": method, "seconds": round(seconds, 2),
               "rhat_max": round(rhat, 4), "ess_bulk_min": round(ess, 1), "divergences": d["divergences"],
               "alpha_mae": round(err, 4)}
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)

    for n in args.sizes:
        logs = subset(n)
        t = time.perf_counter()
        post = fit(logs, task, progress=False, seed=1)
        record("collapsed", n, "nuts", time.perf_counter() - t, post)
        t = time.perf_counter()  # the same shapes again: the compiled sampler is reused
        post = fit(logs, task, progress=False, seed=2)
        record("collapsed, 2nd call", n, "nuts", time.perf_counter() - t, post)
        if not args.no_svi:
            t = time.perf_counter()
            post = fit(logs, task, method="svi", progress=False, seed=1)
            record("collapsed", n, "svi", time.perf_counter() - t, post)
    if args.reference_size:
        logs = subset(args.reference_size)
        t = time.perf_counter()
        post = fit(logs, task, collapse=False, progress=False, seed=1, step_log_likelihood=False)
        record("per-step", args.reference_size, "nuts", time.perf_counter() - t, post)

    # belief update latency, one jitted call per step (dispatch included)
    grid = jnp.asarray([0.0, 0.25, 0.5, 0.75, 1.0])
    belief = jnp.log(jnp.full(5, 0.2))
    belief = bam.belief_update(belief, grid, 0.05, 1, 0, 0, num_actions=2).block_until_ready()
    steps = 20000
    t = time.perf_counter()
    for i in range(steps):
        belief = bam.belief_update(belief, grid, 0.05, 1, 0, i % 2, num_actions=2)
    belief.block_until_ready()
    latency_us = (time.perf_counter() - t) / steps * 1e6

    print("\n| model | participants | method | seconds | R-hat max | bulk ESS min | divergences | mean abs error of alpha |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['participants']} | {r['method']} | {r['seconds']:.1f} | {r['rhat_max']:.3f} | "
              f"{r['ess_bulk_min']:.0f} | {r['divergences']} | {r['alpha_mae']:.3f} |")
    ref = [r for r in rows if r["model"] == "per-step"]
    same = [r for r in rows if r["model"] == "collapsed" and r["method"] == "nuts" and ref and r["participants"] == ref[0]["participants"]]
    if ref and same:
        print(f"\nper-step / collapsed at {ref[0]['participants']} participants: "
              f"{ref[0]['seconds'] / same[0]['seconds']:.1f}x the time")
    print(f"belief_update: {latency_us:.1f} us per step (jitted, one call per step)")
    if args.process:
        import subprocess

        subprocess.run([sys.executable, os.path.join(os.path.dirname(__file__), "bench_process.py"), "--participants",
                        str(args.reference_size or 1000)], check=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"fits": rows, "belief_update_us": latency_us, "devices": jax.local_device_count()}, f, indent=1)


def _process(command):
    """Run a command; ``(seconds, peak RSS bytes, returncode, stderr)`` of that child alone."""
    start = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # a child of our own, so that its getrusage is its alone
        err = os.open(command[-1], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(err, 2)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
        os.execvp(command[0], command[:-1])
    _, status, usage = os.wait4(pid, 0)
    seconds = time.perf_counter() - start
    with open(command[-1]) as f:
        stderr = f.read()
    return seconds, usage.ru_maxrss * 1024, os.waitstatus_to_exitcode(status), stderr


def scale(sizes, workdir, json_path):
    """Whole `coadapt fit bam` processes at ``sizes`` participants, with a 10,000-participant reference."""
    import tempfile

    import numpy as np

    work = workdir or tempfile.mkdtemp(prefix="coadapt-scale-")
    os.makedirs(work, exist_ok=True)
    exe = os.path.join(os.path.dirname(sys.executable), "coadapt")
    rows = []
    for n in sizes:
        logs = os.path.join(work, f"p{n}.parquet")
        if not os.path.exists(logs):
            t = time.perf_counter()
            seconds, rss, rc, err = _process([exe, "simulate", "--quiet", "--participants", str(n), "--sessions", "3",
                                              "--out", logs, os.path.join(work, "sim.err")])
            assert rc == 0, err
            print(f"simulated {n:,} participants x 3 sessions in {seconds:.0f} s", file=sys.stderr)
        out, summary = os.path.join(work, f"f{n}.nc"), os.path.join(work, f"f{n}.json")
        for f in (out, summary):
            if os.path.exists(f):
                os.remove(f)
        seconds, rss, rc, err = _process([exe, "fit", "bam", logs, "--out", out, "--summary", summary,
                                          os.path.join(work, f"fit{n}.err")])
        row = {"participants": n, "seconds": round(seconds, 1), "peak_gb": round(rss / 2**30, 2), "exit": rc,
               "plan": [line for line in err.splitlines() if line.startswith(("output:", "memory:"))]}
        if rc == 0:
            with open(summary) as f:
                report = json.load(f)
            params = report["parameters"]
            row.update(rhat_max=round(report["rhat_max"], 4), ess_bulk_min=round(report["ess_bulk_min"], 1),
                       ess_tail_min=round(report["ess_tail_min"], 1), converged=report["converged"],
                       draws=report["chains"] * report["draws"],
                       shared={k: (params[k]["mean"], params[k]["sd"]) for k in ("alpha_mean", "alpha_concentration", "eps")})
        else:
            row["message"] = err.strip().splitlines()[-1]
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
    # the reference: the same model on a random 10,000-participant subset of the first size, same run
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    first = sizes[0]
    table = pq.read_table(os.path.join(work, f"p{first}.parquet"))
    people = np.unique(np.asarray(table.column("participant").to_pylist(), dtype=object))
    keep = np.random.default_rng(0).choice(people, size=min(10_000, len(people)), replace=False)
    sub = os.path.join(work, f"p{first}-subset.parquet")
    pq.write_table(table.filter(pc.is_in(table.column("participant"), value_set=pa.array(list(keep)))), sub)
    ref_out, ref_summary = os.path.join(work, "ref.nc"), os.path.join(work, "ref.json")
    seconds, rss, rc, err = _process([exe, "fit", "bam", sub, "--out", ref_out, "--summary", ref_summary,
                                      os.path.join(work, "ref.err")])
    with open(ref_summary) as f:
        ref = json.load(f)["parameters"]
    print(f"\n| participants | exit | seconds | peak memory | draws kept | R-hat max | bulk ESS min | tail ESS min |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['participants']:,} | {r['exit']} | {r['seconds']:.0f} | {r['peak_gb']:.2f} GB | {r.get('draws', '-')} | "
              f"{r.get('rhat_max', '-')} | {r.get('ess_bulk_min', '-')} | {r.get('ess_tail_min', '-')} |")
    print(f"| 10,000 subset (reference) | {rc} | {seconds:.0f} | {rss / 2**30:.2f} GB | | | | |")
    for r in rows:
        if "shared" not in r:
            print(f"{r['participants']:,}: {r['message']}")
            continue
        print(f"\nshared parameters at {r['participants']:,} against the 10,000 subset (difference in the subset's sds):")
        for k, (mean, sd) in r["shared"].items():
            print(f"  {k}: {mean:.4f} +/- {sd:.4f} vs {ref[k]['mean']:.4f} +/- {ref[k]['sd']:.4f} "
                  f"({(mean - ref[k]['mean']) / ref[k]['sd']:+.2f} sd)")
    if json_path:
        with open(json_path, "w") as f:
            json.dump({"scale": rows, "reference_seconds": seconds, "reference": ref}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
