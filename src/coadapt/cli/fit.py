"""`coadapt fit <model>`, `coadapt summary`, `coadapt compare` and `coadapt models`."""

from __future__ import annotations

from coadapt.cli._common import UsageError, floats as _floats, log as _log, read_logs as _read_logs, task_of as _task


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


def add_parsers(sub, common) -> None:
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
