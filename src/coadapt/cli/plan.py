"""`coadapt solve`, `coadapt export` and `coadapt plan`: the planner on the command line.

Every option is checked before any work. With ``plan --posterior``, the BAM settings
(``k``, ``eps`` and, for a grid-prior fit, the alpha grid) come from the fit, and a flag
that contradicts the fit is refused rather than silently planned with.
"""

from __future__ import annotations

import argparse
import json
import math
import numbers
import os
import time
from pathlib import Path
from typing import NamedTuple, Optional

from coadapt.cli._common import UsageError, alpha_grid as _alpha_grid, log as _log

DEFAULT_TASK = "table-carrying"
DEFAULT_K = 3
DEFAULT_EPS = 0.05
FORMATS = {"pomdpx": ".pomdpx", "pomdp": ".pomdp"}  # --format: the --out extension it needs
POLICY_SUFFIX = ".npz"
EVALUATION_SECONDS = 30.0
"""Simulation of a grid or point-based policy starts no new batch of episodes past this."""


class Settings(NamedTuple):
    """What the BAM MOMDP is built from.

    Attributes:
      task: the task's registered name.
      k: BAM's history length.
      alpha_grid: the planner's alpha values.
      eps: BAM's noise.
      prior: ``[Y]`` prior over ``alpha_grid`` (``None``: uniform).
    """

    task: str
    k: int
    alpha_grid: tuple
    eps: float
    prior: Optional[object] = None


# --- checks on the options ---------------------------------------------------------------


def _reason(error: OSError) -> str:
    """One line saying why a file operation failed (h5py's own messages are long, some span lines)."""
    text = os.strerror(error.errno) if error.errno else error.strerror or str(error) or type(error).__name__
    return text.splitlines()[0].strip()


def _check_solve_opts(args) -> None:
    """Refuse a ``--grid-resolution`` or ``--episodes`` below 1, a ``--time-limit`` or ``--target-gap`` not above 0."""
    if args.grid_resolution is not None and args.grid_resolution < 1:
        raise UsageError(f"--grid-resolution {args.grid_resolution}: must be at least 1")
    if args.episodes < 1:
        raise UsageError(f"--episodes {args.episodes}: must be at least 1")
    if args.time_limit is not None and not args.time_limit > 0:
        raise UsageError(f"--time-limit {args.time_limit:g}: must be above 0 seconds")
    if args.target_gap is not None and not args.target_gap > 0:
        raise UsageError(f"--target-gap {args.target_gap:g}: must be above 0")


def _check_out(path: str, suffix: str, why: str) -> None:
    """Refuse an output path with the wrong extension or in a place that cannot be written.

    Args:
      path: the ``--out`` value.
      suffix: the extension it must have (compared case-insensitively).
      why: what is written there, for the message.
    """
    target = Path(path)
    if target.suffix.lower() != suffix:
        raise UsageError(f"--out {path!r}: {why} is written as {suffix}; give --out that extension")
    if target.is_dir():
        raise UsageError(f"--out {path!r}: is a directory")
    existing = next(p for p in target.absolute().parents if p.exists())  # the folder it will be made in
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"--out {path!r}: cannot write in {str(existing)!r}")


def _task_name(name: Optional[str]) -> str:
    """``name`` (default `DEFAULT_TASK`) if it is a registered task."""
    from coadapt.tasks import task_names

    name = DEFAULT_TASK if name is None else name
    if name not in task_names():
        raise UsageError(f"--task {name!r}: unknown task (known: {', '.join(task_names())})")
    return name


def _check_task_opts(args) -> Optional[tuple]:
    """Refuse a bad ``--task``, ``--k``, ``--eps`` or ``--alpha-grid``; the grid given, if any."""
    if args.task is not None:
        _task_name(args.task)
    if args.k is not None and args.k < 1:
        raise UsageError(f"--k {args.k}: must be at least 1")
    if args.eps is not None and not 0.0 <= args.eps <= 1.0:
        raise UsageError(f"--eps {args.eps}: must lie in [0, 1]")
    return None if args.alpha_grid is None else _alpha_grid(args.alpha_grid, "--alpha-grid")


def _given_settings(args) -> Settings:
    """The settings the flags give, the defaults filling in what is not given."""
    grid = _check_task_opts(args)
    return Settings(
        task=_task_name(args.task),
        k=DEFAULT_K if args.k is None else args.k,
        alpha_grid=_alpha_grid(None) if grid is None else grid,
        eps=DEFAULT_EPS if args.eps is None else args.eps,
    )


# --- a fitted posterior as the planner's prior ----------------------------------------------


def _read_posterior(path: str):
    """The ``posterior`` group of a netCDF file written by ``coadapt fit bam``."""
    import arviz as az

    try:
        idata = az.from_netcdf(path)
    except OSError as e:
        what = "it" if e.errno else "it as netCDF"  # no errno: the file is there but not netCDF
        raise UsageError(f"--posterior {path}: cannot read {what} ({_reason(e)})") from None
    if "posterior" not in idata.groups():
        raise UsageError(f"{path}: no 'posterior' group (write it with `coadapt fit bam`)")
    posterior = idata.posterior
    model = posterior.attrs.get("model")
    if model != "bam":
        found = "no 'model' attribute" if model is None else f"a fit of model {str(model)!r}"
        raise UsageError(f"{path}: {found}; `coadapt plan` needs a BAM posterior (`coadapt fit bam`)")
    if "alpha" not in posterior:
        raise UsageError(f"{path}: no posterior 'alpha' (write it with `coadapt fit bam`)")
    return posterior


def _attr(posterior, name: str, path: str):
    if name not in posterior.attrs:
        raise UsageError(f"{path}: the posterior has no {name!r} attribute (write it with `coadapt fit bam`)")
    return posterior.attrs[name]


def _fitted_k(posterior, path: str) -> int:
    k = _attr(posterior, "k", path)
    if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 1:
        raise UsageError(f"{path}: attribute k = {k} is not a history length (an integer >= 1)")
    return int(k)


def _fitted_eps(posterior, path: str) -> tuple:
    """The fit's eps and whether it was inferred (then: the posterior mean of its draws)."""
    import numpy as np

    fixed = posterior.attrs.get("eps_fixed", math.nan)
    if not isinstance(fixed, numbers.Real) or not (math.isnan(fixed) or 0.0 <= fixed <= 1.0):
        raise UsageError(f"{path}: attribute eps_fixed = {fixed} is neither NaN (inferred) nor in [0, 1]")
    if not math.isnan(fixed):
        return float(fixed), False
    if "eps" not in posterior:
        raise UsageError(f"{path}: eps was neither fixed (attribute eps_fixed) nor inferred (posterior 'eps')")
    draws = np.asarray(posterior["eps"], np.float64)
    if draws.size == 0 or not np.all(np.isfinite(draws)) or np.any((draws < 0) | (draws > 1)):
        raise UsageError(f"{path}: the posterior 'eps' draws must be finite and in [0, 1]")
    return float(draws.mean()), True


def _fitted_grid(posterior, path: str) -> Optional[tuple]:
    """The alpha grid of a grid-prior fit; ``None`` for a continuous-alpha fit."""
    import numpy as np

    from coadapt.models.bam_model import ALPHA_PRIORS

    prior = _attr(posterior, "alpha_prior", path)
    if prior not in ALPHA_PRIORS:
        raise UsageError(f"{path}: unknown alpha_prior {str(prior)!r} (expected one of: {', '.join(ALPHA_PRIORS)})")
    if prior != "grid":
        return None
    grid = np.atleast_1d(np.asarray(_attr(posterior, "alpha_grid", path), np.float64))
    if grid.ndim != 1 or not np.all((grid >= 0) & (grid <= 1)) or np.any(np.diff(grid) <= 0):
        raise UsageError(f"{path}: attribute alpha_grid = {grid.tolist()} is not increasing in [0, 1]")
    return tuple(float(g) for g in grid)


def _text(values) -> str:
    return ",".join(f"{v:g}" for v in values)


def _refuse(option: str, given: str, path: str, fitted: str) -> None:
    raise UsageError(f"{option} {given} contradicts {path}, {fitted}; drop {option} to plan with the fit's value")


def _planning_grid(given: Optional[tuple], fitted: Optional[tuple], args, path: str) -> tuple:
    """A grid-prior fit's grid (``--alpha-grid`` must equal it); else ``--alpha-grid`` or the default."""
    import numpy as np

    if fitted is None:
        return _alpha_grid(None) if given is None else given
    if given is not None and (len(given) != len(fitted) or not np.allclose(given, fitted, rtol=0, atol=1e-9)):
        _refuse("--alpha-grid", repr(args.alpha_grid), path, f"a grid-prior fit on the alpha grid {_text(fitted)}")
    return fitted


def _posterior_settings(args) -> Settings:
    """The settings of the fit in ``args.posterior``, the flags checked against them."""
    from coadapt.errors import InputError
    from coadapt.planning import prior_from_posterior

    given_grid = _check_task_opts(args)
    path = args.posterior
    posterior = _read_posterior(path)
    k = _fitted_k(posterior, path)
    if args.k is not None and args.k != k:
        _refuse("--k", str(args.k), path, f"which was fitted with k = {k}")
    eps, inferred = _fitted_eps(posterior, path)
    if args.eps is not None and (inferred or not math.isclose(args.eps, eps, rel_tol=1e-9, abs_tol=1e-12)):
        _refuse("--eps", f"{args.eps:g}", path,
                f"which inferred eps (posterior mean {eps:.4g})" if inferred else f"which was fitted with eps = {eps:g}")
    grid = _planning_grid(given_grid, _fitted_grid(posterior, path), args, path)
    try:
        prior = prior_from_posterior(posterior, grid)
    except InputError as e:
        raise UsageError(f"{path}: {e}") from None
    _log(args, f"planning with the fit in {path}: k = {k}, eps = {eps:.4g}{' (posterior mean)' if inferred else ''}, "
               f"prior over alpha {_text(grid)}: {[round(float(p), 3) for p in prior]}")
    return Settings(task=_task_name(args.task), k=k, alpha_grid=grid, eps=eps, prior=prior)


# --- solving and reporting --------------------------------------------------------------------


def _auto_resolution(num_hidden: int, max_points: int = 1001) -> int:
    """The finest Freudenthal resolution with at most ``max_points`` grid points."""
    from coadapt.planning import num_grid_points

    m = 1
    while m < 1000 and num_grid_points(num_hidden, m + 1) <= max_points:
        m += 1
    return m


def _momdp(settings: Settings):
    from coadapt.planning import bam_momdp
    from coadapt.tasks import get_task

    return bam_momdp(get_task(settings.task), k=settings.k, alpha_grid=settings.alpha_grid, eps=settings.eps,
                     prior=settings.prior)


def _policy_value(momdp, solution, args) -> dict:
    """The returned policy's value: exact on the lattice, by simulation on the grid."""
    import jax

    from coadapt.planning import alpha_policy, evaluate_exact, evaluate_policy, solution_policy

    if solution.method == "lattice":
        value = evaluate_exact(momdp, solution)
    else:
        policy = alpha_policy(solution, momdp) if solution.method == "point" else solution_policy(solution, momdp)
        value = evaluate_policy(momdp, policy, jax.random.PRNGKey(args.seed), args.episodes,
                                time_limit=EVALUATION_SECONDS, progress=not args.quiet, label="coadapt solve/evaluate")
    report = {"mean": float(value.mean), "ci95": [float(value.ci95[0]), float(value.ci95[1])], "exact": value.episodes == 0}
    if value.episodes:
        report["episodes"] = int(value.episodes)
    return report


def _solve_report(momdp, args) -> tuple:
    """Solve ``momdp`` and evaluate its policy: the solution and the JSON object of SPEC section 5."""
    from coadapt.planning import solve

    resolution = args.grid_resolution or _auto_resolution(momdp.num_hidden)
    start = time.perf_counter()
    extra = {} if args.target_gap is None else {"gap_tol": args.target_gap}
    try:
        solution = solve(momdp, resolution=resolution, progress=not args.quiet, method=args.method,
                         time_limit=args.time_limit, **extra)
    except ValueError as e:  # a method that cannot fit, or no lattice: refused before any work
        raise UsageError(str(e)) from None
    seconds = time.perf_counter() - start
    lower = float(solution.lower_bound)
    return solution, {
        "value_initial_belief": float(solution.value),
        "upper_bound": float(solution.upper_bound),
        **({} if math.isnan(lower) else {"lower_bound": lower}),  # V* >= this
        "policy_value": _policy_value(momdp, solution, args),
        "grid_points": int(solution.upper.shape[-1]),  # belief nodes per observed state (point: upper-point slots)
        "sweeps": int(solution.sweeps),
        "residual": float(solution.residual),
        "seconds": float(seconds),
        "method": solution.method,
        "states": int(momdp.num_states),
        "hidden_values": int(momdp.num_hidden),
    }


def _report_lines(report: dict) -> list:
    """The text report: the solver's value against its bounds, then what the policy achieves."""
    v, u = report["value_initial_belief"], report["upper_bound"]
    bounds = (f"certified bounds: {report['lower_bound']:.6f} <= V* <= {u:.6f}" if "lower_bound" in report
              else f"certified upper bound: V* <= {u:.6f}")
    pv = report["policy_value"]
    how = ("exact" if pv["exact"]
           else f"95% interval [{pv['ci95'][0]:.6f}, {pv['ci95'][1]:.6f}] from {pv['episodes']} simulated episodes")
    return [
        f"value at the initial belief {v:.6f} (the solver's value; {bounds})",
        f"the returned policy achieves {pv['mean']:.6f} ({how})",
        f"{report['method']}: {report['states']} observed states x {report['grid_points']} belief nodes, "
        f"{report['sweeps']} sweeps, residual {report['residual']:.2e}, {report['seconds']:.2f} s",
    ]


def _print_report(report: dict, args) -> None:
    print(json.dumps(report) if args.json else "\n".join(_report_lines(report)))


# --- the subcommands ------------------------------------------------------------------------


def cmd_solve(args) -> int:
    """``coadapt solve MODEL``: solve a ``.pomdp`` or POMDPX file."""
    from coadapt.planning.formats import FormatError, read_model

    _check_solve_opts(args)
    try:
        momdp = read_model(args.model)
    except FormatError as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        raise UsageError(f"{args.model}: cannot read it ({_reason(e)})") from None
    _log(args, f"read {args.model}: {momdp.num_states} observed states, {momdp.num_hidden} hidden values, {momdp.num_actions} actions")
    _, report = _solve_report(momdp, args)
    _print_report(report, args)
    return 0


def cmd_export(args) -> int:
    """``coadapt export``: write a task's MOMDP for other solvers."""
    from coadapt.planning.formats import write_model

    settings = _given_settings(args)
    _check_out(args.out, FORMATS[args.format], f"a --format {args.format} model")
    momdp = _momdp(settings)
    try:
        write_model(momdp, args.out, args.format)
    except OSError as e:
        raise UsageError(f"--out {args.out}: cannot write it ({_reason(e)})") from None
    _log(args, f"wrote {args.out} ({args.format}: {momdp.num_states} observed states x {momdp.num_hidden} alpha values)")
    return 0


def cmd_plan(args) -> int:
    """``coadapt plan``: solve a task's MOMDP, with a fitted posterior as the prior if given."""
    _check_solve_opts(args)
    if args.out is not None:
        _check_out(args.out, POLICY_SUFFIX, "the policy")
    settings = _posterior_settings(args) if args.posterior else _given_settings(args)
    momdp = _momdp(settings)
    solution, report = _solve_report(momdp, args)
    if args.out is not None:
        from coadapt.planning.store import save_solution

        try:
            save_solution(solution, momdp, args.out)
        except OSError as e:
            raise UsageError(f"--out {args.out}: cannot write it ({_reason(e)})") from None
        _log(args, f"wrote {args.out}")
    _print_report(report, args)
    return 0


def _solve_options() -> argparse.ArgumentParser:
    opts = argparse.ArgumentParser(add_help=False)
    opts.add_argument("--grid-resolution", type=int, default=None, metavar="M",
                      help="resolution M (>= 1) of the Freudenthal belief grid, for models without a count "
                           "lattice (default: the finest with at most 1001 points)")
    opts.add_argument("--json", action="store_true", help="print one JSON object (SPEC section 5) instead of text")
    opts.add_argument("--method", choices=("auto", "lattice", "grid", "point"), default="auto",
                      help="the solver: the count lattice, the Freudenthal grid, point-based value iteration, or "
                           "auto (lattice if there is one, grid if a grid of resolution >= 4 fits, else point)")
    opts.add_argument("--time-limit", type=float, default=None, metavar="S",
                      help="seconds the point-based solver may run before returning its bounds (default: 60)")
    opts.add_argument("--target-gap", type=float, default=None, metavar="G",
                      help="stop when (upper - lower) / |lower| at the initial belief is below G "
                           "(lattice and point; default: 5e-4)")
    opts.add_argument("--episodes", type=int, default=16384, metavar="N",
                      help="episodes (>= 1) simulated to evaluate a grid or point-based policy, at most: no new "
                           f"batch starts after {EVALUATION_SECONDS:g} s; a lattice policy is evaluated exactly "
                           "(default: %(default)s)")
    return opts


def _task_options() -> argparse.ArgumentParser:
    # Defaults are None so that `plan --posterior` can tell a given flag from a default.
    opts = argparse.ArgumentParser(add_help=False)
    opts.add_argument("--task", default=None, metavar="NAME",
                      help=f"a registered task (default: {DEFAULT_TASK}; an unknown name lists the known ones)")
    opts.add_argument("--k", type=int, default=None, help=f"BAM's history length, >= 1 (default: {DEFAULT_K})")
    opts.add_argument("--alpha-grid", default=None, metavar="A1,A2,...",
                      help="the planner's alpha values, increasing in [0, 1] (default: 0,0.25,0.5,0.75,1)")
    opts.add_argument("--eps", type=float, default=None, help=f"BAM's noise, in [0, 1] (default: {DEFAULT_EPS})")
    return opts


def _without_seed(common) -> argparse.ArgumentParser:
    """``common`` less ``--seed``: the parent of ``export``, which draws nothing at random."""
    parent = argparse.ArgumentParser(add_help=False)
    for action in common._actions:  # as argparse's own ``parents=`` copies them
        if action.dest != "seed":
            parent._add_action(action)
    return parent


def add_parsers(sub, common) -> None:
    """The ``solve``, ``export`` and ``plan`` subcommands.

    Args:
      sub: the ``coadapt`` parser's subparsers.
      common: the parent every subcommand takes (``--seed``, ``--quiet``, ...); ``export``
        takes all of it but ``--seed``.
    """
    solve_opts, task_opts = _solve_options(), _task_options()

    p = sub.add_parser("solve", parents=[common, solve_opts], help="solve a .pomdp or POMDPX model")
    p.add_argument("model", help="a Cassandra .pomdp or a POMDPX file (told apart by content)")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("export", parents=[_without_seed(common), task_opts], help="write a task's MOMDP for other solvers")
    p.add_argument("--format", choices=sorted(FORMATS), required=True, help="the file format (SARSOP reads pomdpx)")
    p.add_argument("--out", required=True, help="the file to write, with the format's extension (.pomdpx or .pomdp)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("plan", parents=[common, task_opts, solve_opts], help="solve a task's MOMDP")
    p.add_argument("--posterior", default=None, metavar="POST.nc",
                   help="a posterior from `coadapt fit bam` as the prior over alpha; k, eps and a grid-prior "
                        "fit's alpha grid then come from it, and flags that contradict them are refused")
    p.add_argument("--out", default=None, metavar="POLICY.npz", help="also write the policy tables (.npz)")
    p.set_defaults(func=cmd_plan)
