"""`coadapt fit <model>`, `coadapt models`, `coadapt summary` and `coadapt compare`.

``coadapt fit`` has one subcommand per registered model (`coadapt.models.registry`, entry
points included); its options are the model's `Option` s beside the shared sampler options.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

from coadapt.cli._common import UsageError, log as _log, read_logs as _read_logs, task_of as _task

SHOWN_PARTICIPANTS = 30
SPELLING = {"chains": "--chains", "warmup": "--warmup", "target_accept_prob": "--target-accept", "precision": "--precision",
            "svi_steps": "--svi-steps", "learning_rate": "--learning-rate"}


def _dashed(name: str) -> str:
    return "--" + name.replace("_", "-")


def _model_arguments(p, spec) -> None:
    group = p.add_argument_group(f"{spec.name} options")
    for opt in spec.options:
        if not opt.cli:
            continue
        parse = opt.parse or (type(opt.default) if opt.default is not None else float)
        default = ",".join(f"{v:g}" for v in opt.default) if isinstance(opt.default, tuple) else opt.default
        group.add_argument(_dashed(opt.name), dest=f"opt_{opt.name}", type=_typed(parse, _dashed(opt.name)),
                           choices=opt.choices, default=None, metavar=None if opt.choices else opt.name.upper(),
                           help=opt.help + ("" if opt.default is None else f" (default: {default})"))


def _typed(parse, flag):
    def convert(text):
        try:
            return parse(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"cannot read {text!r}") from None

    convert.__name__ = flag
    return convert


def _sampler_arguments(p) -> None:
    g = p.add_argument_group("sampler")
    g.add_argument("--method", choices=["nuts", "svi"], default="nuts", help="NUTS (MCMC) or SVI (variational)")
    g.add_argument("--chains", type=int, default=None, help="NUTS chains (default 4)")
    g.add_argument("--draws", type=int, default=None,
                   help="posterior draws: per chain for NUTS (default 1000), from the guide for SVI (default 4000)")
    g.add_argument("--warmup", type=int, default=None, help="NUTS warmup iterations per chain (default 1000)")
    g.add_argument("--target-accept", type=float, default=None, help="NUTS step-size target (default 0.8)")
    g.add_argument("--precision", choices=["auto", "float32", "float64"], default=None,
                   help="NUTS floating type (default auto: float64 when the log density is too large for float32, "
                        "as past about 100,000 participants)")
    g.add_argument("--svi-steps", type=int, default=None, help="SVI optimisation steps (default 3000)")
    g.add_argument("--learning-rate", type=float, default=None, help="SVI peak learning rate (default 0.05)")
    o = p.add_argument_group("output (planned before sampling; see docs/scale.md)")
    o.add_argument("--thin", type=_auto_int("--thin"), default="auto",
                   help="keep every N-th draw of each chain (default auto: all, unless a participant-indexed variable "
                        "would pass 2e8 values)")
    o.add_argument("--prior-draws", type=_auto_int("--prior-draws", zero=True), default="auto",
                   help="draws in the prior group, 0 for none (default auto: 1000, fewer past 20,000 participants)")
    o.add_argument("--step-log-likelihood", choices=["auto", "yes", "no"], default="auto",
                   help="store the per-step log-likelihood (default auto: unless it passes 5e7 values)")
    o.add_argument("--shard", action="store_true",
                   help="split the count rows over every JAX device (--devices on CPU, GPUs, or all hosts' devices "
                        "with COADAPT_DISTRIBUTED=1); the chains then run vectorised")
    o.add_argument("--max-memory", type=float, default=None, metavar="GB",
                   help="refuse a fit whose planned peak memory passes this (default: the memory available now)")


def _auto_int(flag, zero=False):
    def convert(text):
        if text == "auto":
            return text
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"cannot read {text!r}: a whole number or auto") from None
        if value < (0 if zero else 1):
            raise argparse.ArgumentTypeError(f"{value}: at least {0 if zero else 1}")
        return value

    convert.__name__ = flag
    return convert


OUTPUT_SPELLING = {"thin": "--thin ", "out": "--out ", "step_log_likelihood": "--step-log-likelihood no",
                   "prior_draws": "--prior-draws "}


def cmd_fit(args) -> int:
    from coadapt._atomic import atomic_path
    from coadapt.errors import ConvergenceWarning, CriterionWarning, InputError
    from coadapt.inference import fit, settings
    from coadapt.models import get_model

    spec = get_model(args.model)
    if not args.out.endswith(".nc"):
        raise UsageError(f"--out {args.out!r}: the posterior is written as netCDF, use a .nc name")
    if args.max_memory is not None and not args.max_memory > 0:
        raise UsageError(f"--max-memory {args.max_memory}: a positive number of GB expected")
    if args.summary and not args.summary.endswith(".json"):
        raise UsageError(f"--summary {args.summary!r}: the summary is written as JSON, use a .json name")
    sampler = dict(chains=args.chains, draws=args.draws, warmup=args.warmup, target_accept_prob=args.target_accept,
                   precision=args.precision, svi_steps=args.svi_steps, learning_rate=args.learning_rate)
    options = {opt.name: getattr(args, f"opt_{opt.name}") for opt in spec.options
               if opt.cli and getattr(args, f"opt_{opt.name}") is not None}
    try:
        settings(args.method, **sampler, spell=SPELLING)
        spec.resolve(options)
    except InputError as e:
        raise UsageError(str(e)) from None
    task = _task(args)
    from coadapt.inference.output import check_rows
    from coadapt.logs import count_rows

    check_rows(count_rows(args.logs), None if args.max_memory is None else args.max_memory * 2**30)
    sessions = _read_logs(args.logs, task)
    _log(args, f"read {sessions.num_sessions} sessions of {sessions.num_participants} participants; "
               f"fitting {spec.name} by {args.method}" + "".join(f", {k}={v}" for k, v in options.items()))
    selection = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        warnings.simplefilter("always", CriterionWarning)
        output = dict(thin=args.thin, prior_draws=args.prior_draws,
                      step_log_likelihood={"auto": "auto", "yes": True, "no": False}[args.step_log_likelihood],
                      memory_limit=None if args.max_memory is None else args.max_memory * 2**30, shard=args.shard)
        if spec.select is None:  # written by the fit itself, the participant groups in blocks
            idata = fit(sessions, task, model=spec.name, method=args.method, seed=args.seed, progress=not args.quiet,
                        out=args.out, spell=OUTPUT_SPELLING, **output, **sampler, **options)
        else:
            selection = _fit_selected(args, spec, sessions, task, sampler, {**output, **options})
            idata = selection.best
            with atomic_path(args.out) as tmp:
                idata.to_netcdf(tmp, compress=False)
    if selection is not None and not args.quiet:
        print(format_selection(selection))
    _report(idata, args, caught, spec)
    _log(args, f"wrote {args.out}" + (f" and {args.summary}" if args.summary else ""))
    return 0


def _fit_selected(args, spec, sessions, task, sampler, options):
    """``fit <model>`` for a model with `HumanModel.select`: every value 1 .. --k-max, or the one given."""
    from coadapt.inference import fit_selected

    over, flag = spec.select[:2]
    k_max = getattr(args, f"select_{flag}")
    if over in options:
        if k_max is not None:
            raise UsageError(f"{_dashed(over)} fits one model, {_dashed(flag)} selects among several: give one of them")
        values = [options.pop(over)]
    else:
        k_max = spec.select[2] if k_max is None else k_max
        if k_max < 1:
            raise UsageError(f"{_dashed(flag)} {k_max}: at least 1")
        values = list(range(1, k_max + 1))
    _log(args, f"{over} = {', '.join(map(str, values))}: one fit each, kept by participant PSIS-LOO")
    return fit_selected(sessions, task, spec.name, over=over, values=values, method=args.method, seed=args.seed,
                        progress=not args.quiet, **sampler, **options)


def format_selection(selection) -> str:
    """The criterion table of a model selection as text."""
    table = selection.table.copy()
    table["chosen"] = ["<-" if c else "" for c in table["chosen"]]
    return (f"model selection over {selection.option} by PSIS-LOO over participants (higher elpd_loo is better; "
            f"the smallest {selection.option} within max(4, 2 dse) of the best is kept):\n"
            + table.to_string(float_format=lambda v: f"{v:.3f}"))


def _report(idata, args, caught=(), spec=None) -> None:
    """Print the summary (stdout), write --summary JSON, and warn on stderr (even with --quiet)."""
    from coadapt.errors import ConvergenceWarning, CriterionWarning
    from coadapt.inference import summary, summary_json

    table = summary(idata)
    report = summary_json(idata, table)
    if getattr(args, "summary", None):
        from coadapt._atomic import atomic_path

        written = spec.summarize(idata) if spec is not None and spec.summarize is not None else report
        with atomic_path(args.summary) as tmp, open(tmp, "w") as f:
            json.dump(written, f, indent=1)
    if not getattr(args, "quiet", False) or getattr(args, "print_summary", False):
        if spec is None:
            from coadapt.models import get_model, model_names

            name = idata.posterior.attrs.get("model")
            spec = get_model(name) if name in model_names() else None
        headline = spec.headline if spec is not None and not getattr(args, "all", False) else ()
        if headline:
            other = [i for i in table.index if i.split("[")[0] not in headline]
            shown_table = table.drop(index=other)
        else:
            other, shown_table = [], table
        print(format_summary(idata, shown_table, show_all=getattr(args, "all", False)))
        if other:
            print(f"({len(other)} rows of {', '.join(sorted({i.split('[')[0] for i in other}))} not shown: "
                  "`coadapt summary POST.nc --all` shows them; every row is in the convergence checks)")
    for w in caught:
        if issubclass(w.category, (ConvergenceWarning, CriterionWarning)):
            print(f"coadapt: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if not caught and not report["converged"]:
        print(f"coadapt: warning: the fit did not converge: {'; '.join(report['problems'])}", file=sys.stderr)


def format_summary(idata, table, show_all: bool = False) -> str:
    """The summary table as text: population parameters, then the first participants."""
    participant_rows = [i for i in table.index if "[" in i]
    hidden = [] if show_all else participant_rows[SHOWN_PARTICIPANTS:]
    shown = table.drop(index=hidden)
    post = idata.posterior
    method = post.attrs.get("method", "?")
    lines = [shown.to_string(float_format=lambda v: f"{v:.3f}")]
    if hidden:
        rest = table.loc[hidden]
        note = f"... {len(hidden)} more participant rows not shown"
        if "r_hat" in rest:
            note += (f" (among them: worst R-hat {rest['r_hat'].max():.3f} at {rest['r_hat'].idxmax()}, "
                     f"least bulk ESS {rest['ess_bulk'].min():.0f} at {rest['ess_bulk'].idxmin()})")
        lines.append(note + "; all rows: --summary FILE.json, or `coadapt summary POST.nc --all`")
    if method == "nuts":
        div = int(idata.sample_stats["diverging"].values.sum()) if "sample_stats" in idata.groups() else 0
        lines.append(f"NUTS: {post.sizes['chain']} chains x {post.sizes['draw']} draws, {div} divergences")
    elif method == "svi":
        from coadapt.inference import svi_convergence

        c = svi_convergence(idata["svi"]["loss"].values)
        lines.append(f"SVI: {idata['svi'].sizes['svi_step']} steps, ELBO {c['elbo']:.2f} "
                     f"(change over the last tenth {c['elbo_change']:+.3g} +/- {c['elbo_change_se']:.2g}: "
                     f"{'converged' if c['converged'] else 'NOT converged'}); {post.sizes['draw']} draws from the guide")
    else:
        lines.append(f"exact posterior: {post.sizes['chain'] * post.sizes['draw']} independent draws")
    return "\n".join(lines)


def cmd_summary(args) -> int:
    import arviz as az

    try:
        idata = az.from_netcdf(args.posterior)
    except (OSError, ValueError) as e:
        raise UsageError(f"{args.posterior}: cannot read the posterior ({e})") from None
    if "posterior" not in idata.groups():
        raise UsageError(f"{args.posterior}: no posterior group")
    if args.json:
        from coadapt.inference import summary_json

        print(json.dumps(summary_json(idata)))
        return 0
    args.print_summary = True
    _report(idata, args)
    return 0


def cmd_models(args) -> int:
    from coadapt.models import get_model, model_names

    for name in model_names():
        spec = get_model(name)
        print(f"{name:12s} {spec.description}")
    return 0


def cmd_compare(args) -> int:
    from coadapt.cli._common import floats
    from coadapt.inference import compare_k

    ks = tuple(int(k) for k in floats(args.ks, "--k"))
    if any(k < 1 for k in ks):
        raise UsageError(f"--k {args.ks!r}: history lengths >= 1 expected")
    if args.eps is not None and not 0.0 <= args.eps <= 1.0:
        raise UsageError(f"--eps {args.eps}: must lie in [0, 1]")
    task = _task(args)
    sessions = _read_logs(args.logs, task)
    _log(args, f"read {sessions.num_sessions} sessions of {sessions.num_participants} participants; comparing BAM "
               f"k = {', '.join(map(str, ks))}{' and the alpha = 0 null' if not args.no_null else ''} by participant LOO")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        table, _ = compare_k(sessions, task, ks=ks, include_null=not args.no_null, eps=args.eps, seed=args.seed,
                             progress=not args.quiet, draws=args.draws)
    for w in caught:
        print(f"coadapt: warning: {w.message}", file=sys.stderr)
    if args.json:
        print(table.to_json(orient="index"))
    else:
        print(table.to_string(float_format=lambda v: f"{v:.3f}"))
    return 0


def add_parsers(sub, common) -> None:
    """``fit <model>`` (one per registered model), ``models``, ``summary``, ``compare``."""
    from coadapt.models import get_model, model_names

    fit_p = sub.add_parser("fit", help="fit a human model to logs (one subcommand per registered model)",
                           description="Fit a registered human model to session logs. Models: "
                           + "; ".join(f"{n}: {get_model(n).description}" for n in model_names()))
    fit_sub = fit_p.add_subparsers(dest="model", required=True, metavar="MODEL")
    for name in model_names():
        spec = get_model(name)
        p = fit_sub.add_parser(name, parents=[common], help=spec.description, description=spec.description)
        p.add_argument("logs", nargs="+", help="log files or directories (.csv, .parquet, .jsonl)")
        p.add_argument("--task", default="table-carrying", help="the task the logs are of (default: table-carrying)")
        p.add_argument("--out", required=True, help="the posterior, netCDF (.nc)")
        p.add_argument("--summary", default=None, help="also write the summary as JSON (.json)")
        _sampler_arguments(p)
        _model_arguments(p, spec)
        if spec.select is not None:
            over, flag, default = spec.select[:3]
            p.add_argument(_dashed(flag), dest=f"select_{flag}", type=int, default=None,
                           help=f"fit {over} = 1 .. {flag.upper()} and keep one by participant PSIS-LOO "
                                f"(default: {default}; {_dashed(over)} fits one)")
        p.set_defaults(func=cmd_fit)

    p = sub.add_parser("models", parents=[common], help="list the registered human models")
    p.set_defaults(func=cmd_models)

    p = sub.add_parser("summary", parents=[common], help="print the summary of a saved fit")
    p.add_argument("posterior", help="a posterior written by `coadapt fit` (.nc)")
    p.add_argument("--all", action="store_true", help="show every participant's row")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=cmd_summary)

    p = sub.add_parser("compare", parents=[common], help="compare BAM's history lengths k by participant PSIS-LOO")
    p.add_argument("logs", nargs="+", help="log files or directories")
    p.add_argument("--task", default="table-carrying", help="the task the logs are of")
    p.add_argument("--k", dest="ks", default="1,2,3", help="history lengths to compare (default: 1,2,3)")
    p.add_argument("--eps", type=float, default=None, help="fix eps in every model (default: inferred)")
    p.add_argument("--draws", type=int, default=1000, help="NUTS draws per chain of each fit")
    p.add_argument("--no-null", action="store_true", help="leave out the non-adaptive null (alpha = 0)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(func=cmd_compare)
