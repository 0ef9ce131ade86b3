"""`coadapt solve`, `coadapt export` and `coadapt plan`: the planner on the command line."""

from __future__ import annotations

import argparse
import json
import math
import time

from coadapt.cli._common import UsageError, floats as _floats, log as _log, task_of as _task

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


def add_parsers(sub, common) -> None:
    """The ``solve``, ``export`` and ``plan`` subcommands."""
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
