"""The ``coadapt`` command (SPEC section 5): one thin function per subcommand.

Exit codes: 0 success, 2 bad input or usage (message on stderr, nothing written),
1 internal error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback


class UsageError(ValueError):
    """Bad input from the user: exit code 2."""


def _log(args, message: str) -> None:
    if not getattr(args, "quiet", False):
        print(message, file=sys.stderr, flush=True)


def _floats(text: str, what: str) -> tuple:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def _task(args):
    from coadapt.tasks import get_task

    try:
        return get_task(args.task)
    except KeyError as e:
        raise UsageError(str(e.args[0])) from None


def _read_logs(paths, task):
    from coadapt.logs import LogError, read_logs

    try:
        return read_logs(paths, task)
    except LogError as e:
        raise UsageError(str(e)) from None


# --- subcommands -------------------------------------------------------------------------


def cmd_simulate(args) -> int:
    import jax

    from coadapt.logs import write_logs
    from coadapt.models import bam
    from coadapt.models.population import sample_alpha
    from coadapt.robots import fixed_robot, follow_robot
    from coadapt.tasks import simulate

    task = _task(args)
    try:
        key_alpha, key_sim = jax.random.split(jax.random.PRNGKey(args.seed))
        alpha = sample_alpha(args.alpha_dist, args.participants, key_alpha)
    except ValueError as e:
        raise UsageError(str(e)) from None
    robot = {"fixed": fixed_robot, "follow": follow_robot}[args.robot](task)
    params = bam.Params.create(alpha, eps=args.eps, preferred_mode=task.preferred_mode)
    _log(args, f"simulating {args.participants} participants x {args.sessions} sessions ({task.name}, {args.robot} robot, BAM k={args.k})")
    sessions, _ = simulate(task, robot, bam.human_policy(task, args.k), params, key_sim, args.sessions, args.max_steps)
    write_logs(sessions, args.out)
    if args.truth:
        from coadapt._atomic import atomic_path

        truth = {str(pid): float(a) for pid, a in zip(sessions.participant_ids, alpha)}
        with atomic_path(args.truth) as tmp, open(tmp, "w") as f:
            json.dump({"alpha": truth, "eps": args.eps, "k": args.k}, f, indent=1)
    _log(args, f"wrote {args.out}")
    return 0


def cmd_fit_bam(args) -> int:
    from coadapt._atomic import atomic_path
    from coadapt.inference import fit, summary

    task = _task(args)
    if not args.out.endswith(".nc"):
        raise UsageError(f"--out {args.out!r}: the posterior is written as netCDF, use a .nc name")
    if args.alpha_prior not in ("hierarchical", "uniform", "grid"):
        raise UsageError(f"--alpha-prior {args.alpha_prior!r}: expected hierarchical, uniform or grid")
    grid = _floats(args.alpha_grid, "--alpha-grid")
    if args.eps is not None and not 0.0 <= args.eps <= 1.0:
        raise UsageError(f"--eps {args.eps}: must lie in [0, 1]")
    sessions = _read_logs(args.logs, task)
    _log(args, f"read {sessions.num_sessions} sessions of {sessions.num_participants} participants; fitting BAM (k={args.k}, {args.alpha_prior} prior, {args.method})")
    try:
        idata = fit(
            sessions, task, model="bam", k=args.k, alpha_prior=args.alpha_prior, alpha_grid=grid, eps=args.eps,
            method=args.method, chains=args.chains, draws=args.draws, warmup=args.warmup, seed=args.seed,
            progress=not args.quiet,
        )
    except ValueError as e:  # e.g. an action of probability zero under eps = 0
        raise UsageError(str(e)) from None
    with atomic_path(args.out) as tmp:
        idata.to_netcdf(tmp)
    summary(idata, quiet=args.quiet)
    _log(args, f"wrote {args.out}")
    return 0


def _auto_resolution(num_hidden: int, max_points: int = 1001) -> int:
    """The finest Freudenthal resolution with at most ``max_points`` grid points."""
    from coadapt.planning import num_grid_points

    m = 1
    while m < 1000 and num_grid_points(num_hidden, m + 1) <= max_points:
        m += 1
    return m


def _solve_report(momdp, args) -> dict:
    """Solve ``momdp`` and evaluate its policy: the JSON object of SPEC section 5."""
    import jax

    from coadapt.planning import evaluate_exact, evaluate_policy, solution_policy, solve

    resolution = args.grid_resolution or _auto_resolution(momdp.num_hidden)
    start = time.perf_counter()
    solution = solve(momdp, resolution=resolution, progress=not args.quiet)
    seconds = time.perf_counter() - start
    if solution.method == "lattice":
        value = evaluate_exact(momdp, solution)
    else:
        value = evaluate_policy(momdp, solution_policy(solution, momdp), jax.random.PRNGKey(args.seed), args.episodes)
    return solution, {
        "value_initial_belief": float(solution.value),
        "upper_bound": float(solution.upper_bound),
        **({} if math.isnan(solution.lower_bound) else {"lower_bound": float(solution.lower_bound)}),  # V* >= this
        "policy_value": {"mean": float(value.mean), "ci95": [float(value.ci95[0]), float(value.ci95[1])]},
        "grid_points": int(solution.upper.shape[-1]),  # belief nodes per observed state
        "sweeps": int(solution.sweeps),
        "residual": float(solution.residual),
        "seconds": float(seconds),
        "method": solution.method,
        "states": int(momdp.num_states),
        "hidden_values": int(momdp.num_hidden),
    }


def _print_report(report: dict, args) -> None:
    if args.json:
        print(json.dumps(report))
    else:
        pv = report["policy_value"]
        lower = f", lower bound {report['lower_bound']:.6f}" if "lower_bound" in report else ""
        print(f"value at the initial belief {report['value_initial_belief']:.6f}  (upper bound {report['upper_bound']:.6f}{lower})")
        print(f"policy value {pv['mean']:.6f}  95% [{pv['ci95'][0]:.6f}, {pv['ci95'][1]:.6f}]")
        print(f"{report['method']}: {report['states']} observed states x {report['grid_points']} belief nodes, "
              f"{report['sweeps']} sweeps, residual {report['residual']:.2e}, {report['seconds']:.2f} s")


def cmd_solve(args) -> int:
    from coadapt.planning.formats import FormatError, read_model

    try:
        momdp = read_model(args.model)
    except FormatError as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        raise UsageError(f"{args.model}: {e.strerror or e}") from None
    _log(args, f"read {args.model}: {momdp.num_states} observed states, {momdp.num_hidden} hidden values, {momdp.num_actions} actions")
    _, report = _solve_report(momdp, args)
    _print_report(report, args)
    return 0


def _task_momdp(args, prior=None, eps=None):
    from coadapt.planning import bam_momdp

    task = _task(args)
    grid = _floats(args.alpha_grid, "--alpha-grid")
    if any(not 0 <= g <= 1 for g in grid) or list(grid) != sorted(set(grid)):
        raise UsageError(f"--alpha-grid {args.alpha_grid!r}: increasing values in [0, 1] expected")
    return bam_momdp(task, k=args.k, alpha_grid=grid, eps=args.eps if eps is None else eps, prior=prior)


def cmd_export(args) -> int:
    from coadapt.planning.formats import write_model

    momdp = _task_momdp(args)
    write_model(momdp, args.out, args.format)
    _log(args, f"wrote {args.out} ({args.format}: {momdp.num_states} observed states x {momdp.num_hidden} alpha values)")
    return 0


def cmd_plan(args) -> int:
    prior, eps = None, None
    if args.posterior:
        import arviz as az

        from coadapt.planning import prior_from_posterior

        try:
            idata = az.from_netcdf(args.posterior)
        except (OSError, ValueError) as e:
            raise UsageError(f"{args.posterior}: cannot read the posterior ({e})") from None
        if "posterior" not in idata.groups() or "alpha" not in idata.posterior:
            raise UsageError(f"{args.posterior}: no posterior 'alpha' (write it with `coadapt fit bam`)")
        prior = prior_from_posterior(idata, _floats(args.alpha_grid, "--alpha-grid"))
        if "eps" in idata.posterior:
            eps = float(idata.posterior["eps"].mean())
        _log(args, f"prior over alpha from {args.posterior}: {[round(float(p), 3) for p in prior]}" + (f", eps = {eps:.3f}" if eps is not None else ""))
    momdp = _task_momdp(args, prior=prior, eps=eps)
    solution, report = _solve_report(momdp, args)
    if args.out:
        from coadapt.planning.store import save_solution

        save_solution(solution, momdp, args.out)
        _log(args, f"wrote {args.out}")
    _print_report(report, args)
    return 0


def cmd_demo(args) -> int:
    from coadapt.studies.demo import run_demo

    return run_demo(out_dir=args.out, seed=args.seed, quiet=args.quiet)


# --- the parser ----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--seed", type=int, default=0, help="random seed (every result is reproducible with it)")
    common.add_argument("--quiet", action="store_true", help="no progress on stderr")

    parser = argparse.ArgumentParser(prog="coadapt", description="Model, fit and plan against human adaptation to robots.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", parents=[common], help="write synthetic session logs")
    p.add_argument("--task", default="table-carrying")
    p.add_argument("--participants", type=int, required=True)
    p.add_argument("--sessions", type=int, default=3)
    p.add_argument("--out", required=True, help="logs file: .csv, .parquet or .jsonl")
    p.add_argument("--alpha-dist", default="uniform", help="uniform | beta:A,B | fixed:V | choice:V1,V2,...")
    p.add_argument("--eps", type=float, default=0.05)
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--robot", choices=["fixed", "follow"], default="fixed")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--truth", default=None, help="also write the true alpha per participant as JSON")
    p.set_defaults(func=cmd_simulate)

    fit_p = sub.add_parser("fit", help="fit a human model to logs")
    fit_sub = fit_p.add_subparsers(dest="model", required=True)
    p = fit_sub.add_parser("bam", parents=[common], help="fit the bounded-memory adaptation model")
    p.add_argument("logs", nargs="+", help="log files or directories")
    p.add_argument("--task", default="table-carrying")
    p.add_argument("--out", required=True, help="posterior, netCDF (.nc)")
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--eps", type=float, default=None, help="fix eps (default: inferred, Beta(1, 19) prior)")
    p.add_argument("--alpha-prior", default="hierarchical", help="hierarchical | uniform | grid")
    p.add_argument("--alpha-grid", default="0,0.25,0.5,0.75,1")
    p.add_argument("--method", choices=["nuts", "svi"], default="nuts")
    p.add_argument("--chains", type=int, default=4)
    p.add_argument("--draws", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=1000)
    p.set_defaults(func=cmd_fit_bam)

    solve_opts = argparse.ArgumentParser(add_help=False)
    solve_opts.add_argument("--grid-resolution", type=int, default=None,
                            help="M of the Freudenthal belief grid for general models (default: the finest with <= 1001 points)")
    solve_opts.add_argument("--json", action="store_true", help="print one JSON object")
    solve_opts.add_argument("--episodes", type=int, default=16384, help="episodes to evaluate a grid policy by simulation")

    p = sub.add_parser("solve", parents=[common, solve_opts], help="solve a .pomdp or POMDPX model")
    p.add_argument("model")
    p.set_defaults(func=cmd_solve)

    task_opts = argparse.ArgumentParser(add_help=False)
    task_opts.add_argument("--task", default="table-carrying")
    task_opts.add_argument("--k", type=int, default=3)
    task_opts.add_argument("--alpha-grid", default="0,0.25,0.5,0.75,1")
    task_opts.add_argument("--eps", type=float, default=0.05)

    p = sub.add_parser("export", parents=[common, task_opts], help="write a task's MOMDP for other solvers")
    p.add_argument("--format", choices=["pomdpx", "pomdp"], required=True)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("plan", parents=[common, task_opts, solve_opts], help="solve a task's MOMDP")
    p.add_argument("--posterior", default=None, help="a fitted posterior (.nc) as the prior over alpha")
    p.add_argument("--out", default=None, help="write the policy tables (.npz)")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("demo", parents=[common], help="the main job end to end on built-in data")
    p.add_argument("--out", default="coadapt-demo", help="folder for the figures")
    p.set_defaults(func=cmd_demo)
    return parser


def _host_devices(count: int = 4) -> None:
    """Give JAX several host devices so NUTS chains run in parallel on CPU.

    Must run before JAX starts; a user's own ``XLA_FLAGS`` device count wins.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags and "jax" not in sys.modules:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


def main(argv=None) -> int:
    _host_devices()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"coadapt: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("coadapt: interrupted", file=sys.stderr)
        return 1
    except Exception:  # noqa: BLE001 - the one place that turns crashes into exit code 1
        print("coadapt: internal error", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
