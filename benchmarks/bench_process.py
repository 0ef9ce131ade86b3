"""Whole-process timing: `coadapt fit bam` against the same BAM model in PyMC, on the same logs.

Writes a table-carrying log of N participants x 3 sessions with
``coadapt simulate --task table-carrying --participants N --sessions 3 --seed 0``, then times
each of these as a whole process (``time.perf_counter`` around ``subprocess.run``: start-up,
imports, reading the log, compilation, sampling and writing included):

1. ``coadapt fit bam LOGS.csv --out post.nc --quiet`` with a fresh, empty persistent
   compilation cache (``COADAPT_CACHE_DIR`` and, as a fallback, ``JAX_COMPILATION_CACHE_DIR``
   set to a new temporary directory);
2. the same command again, with that cache now populated;
3. ``benchmarks/pymc_bam.py LOGS.csv`` (PyMC, 4 chains x 1000 draws after 1000 tuning, 2
   cores) under a separate PyMC environment; skipped with a message if there is none.
   PyTensor keeps its own compiled-code cache (``~/.pytensor``), warm after its first
   run; ``--pymc-cold`` gives it a fresh one too.

Prints a markdown table of the seconds (the fastest of ``--repeats``) and the ratios
coadapt-fresh / PyMC and coadapt-cached / PyMC, with PyMC's R-hat, bulk ESS and
divergences; ``--json FILE`` also writes them. The machine's load average is printed
before and after, since other work on the machine skews whole-process times.

Run (from the repository root, with the project's environment):

    .venv/bin/python benchmarks/bench_process.py [--participants 1000] [--repeats 1]
        [--pymc-python /work/pymc-venv/bin/python] [--pymc-cold] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_PYMC_PYTHON = "/work/pymc-venv/bin/python"


def find_coadapt() -> str:
    """The `coadapt` console script next to this Python, else the one on PATH."""
    beside = Path(sys.executable).parent / "coadapt"
    if beside.exists():
        return str(beside)
    found = shutil.which("coadapt")
    if found is None:
        sys.exit("cannot find the coadapt console script (install the project, or run with its venv's python)")
    return found


def timed(cmd, env=None, what="") -> tuple[float, str]:
    """Run ``cmd`` to completion; return (wall seconds, stdout). Exits if it fails."""
    t = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        sys.exit(f"{what or cmd[0]} failed with exit code {proc.returncode}")
    return seconds, proc.stdout


def dir_size(path: str) -> tuple[int, int]:
    """(number of files, bytes) under ``path``."""
    files = [p for p in Path(path).rglob("*") if p.is_file()]
    return len(files), sum(p.stat().st_size for p in files)


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=1, help="runs of each; the table shows the fastest")
    parser.add_argument("--pymc-python", default=DEFAULT_PYMC_PYTHON, help="python of an environment with pymc")
    parser.add_argument("--pymc-cold", action="store_true", help="give PyTensor an empty compile cache on each run")
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args(argv)

    coadapt = find_coadapt()
    have_pymc = Path(args.pymc_python).exists()
    times = {"coadapt fresh cache": [], "coadapt cached": [], "pymc": []}
    pymc_runs = []
    cache_after_fresh = []
    load_before = load()
    print(f"{os.cpu_count()} CPUs, load average (1/5/15 min) {load_before}; coadapt: {coadapt}", file=sys.stderr)

    with tempfile.TemporaryDirectory(prefix="bench_process_") as work:
        logs = os.path.join(work, "logs.csv")
        post = os.path.join(work, "post.nc")
        env = {k: v for k, v in os.environ.items() if k not in ("COADAPT_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR")}
        seconds, _ = timed([coadapt, "simulate", "--task", "table-carrying", "--participants", str(args.participants),
                            "--sessions", "3", "--out", logs, "--seed", "0", "--quiet"], env=env, what="coadapt simulate")
        print(f"wrote {args.participants} participants x 3 sessions in {seconds:.1f} s", file=sys.stderr)

        fit_cmd = [coadapt, "fit", "bam", logs, "--out", post, "--quiet"]
        for r in range(args.repeats):
            cache = tempfile.mkdtemp(prefix="cache_", dir=work)
            cache_env = dict(env, COADAPT_CACHE_DIR=cache, JAX_COMPILATION_CACHE_DIR=cache)
            seconds, _ = timed(fit_cmd, env=cache_env, what="coadapt fit bam (fresh cache)")
            times["coadapt fresh cache"].append(seconds)
            cache_after_fresh.append(dir_size(cache))
            print(f"[{r + 1}] coadapt, fresh cache: {seconds:.1f} s; cache then held "
                  f"{cache_after_fresh[-1][0]} files, {cache_after_fresh[-1][1] / 1e6:.1f} MB", file=sys.stderr)
            seconds, _ = timed(fit_cmd, env=cache_env, what="coadapt fit bam (cached)")
            times["coadapt cached"].append(seconds)
            print(f"[{r + 1}] coadapt, cached: {seconds:.1f} s", file=sys.stderr)
            if have_pymc:
                pymc_env = dict(env)
                if args.pymc_cold:
                    pymc_env["PYTENSOR_FLAGS"] = f"base_compiledir={tempfile.mkdtemp(prefix='pytensor_', dir=work)}"
                seconds, out = timed([args.pymc_python, str(HERE / "pymc_bam.py"), logs], env=pymc_env, what="pymc_bam.py")
                times["pymc"].append(seconds)
                pymc_runs.append(json.loads(out.strip().splitlines()[-1]))
                print(f"[{r + 1}] PyMC: {seconds:.1f} s  {json.dumps(pymc_runs[-1])}", file=sys.stderr)
        if not have_pymc:
            print(f"no PyMC environment at {args.pymc_python}: PyMC skipped "
                  "(python3 -m venv /work/pymc-venv && /work/pymc-venv/bin/pip install pymc)", file=sys.stderr)

    best = {name: min(v) for name, v in times.items() if v}
    ratios = {}
    if "pymc" in best:
        ratios = {"coadapt fresh / pymc": best["coadapt fresh cache"] / best["pymc"],
                  "coadapt cached / pymc": best["coadapt cached"] / best["pymc"]}
    load_after = load()

    print(f"\nWhole-process seconds, {args.participants} participants x 3 sessions, "
          f"best of {args.repeats} ({os.cpu_count()} CPUs; load {load_before} before, {load_after} after)\n")
    print("| run | seconds | / PyMC |")
    print("|---|---:|---:|")
    for name, seconds in best.items():
        ratio = f"{seconds / best['pymc']:.3f}" if "pymc" in best else "n/a"
        print(f"| {name} | {seconds:.1f} | {ratio} |")
    if pymc_runs:
        last = pymc_runs[-1]
        print(f"\nPyMC: R-hat max {last['rhat_max']}, bulk ESS min {last['ess_bulk_min']}, "
              f"{last.get('divergences', '?')} divergences, sampling {last.get('seconds_sampling', '?')} s "
              f"of {last['seconds_in_process']} s in process")

    if args.json:
        with open(args.json, "w") as f:
            json.dump({"participants": args.participants, "sessions": 3, "repeats": args.repeats,
                       "cpus": os.cpu_count(), "load_before": load_before, "load_after": load_after,
                       "seconds": times, "best_seconds": best, "ratios": ratios,
                       "cache_after_fresh_files_bytes": cache_after_fresh, "pymc": pymc_runs,
                       "pymc_cold_compiledir": args.pymc_cold}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
