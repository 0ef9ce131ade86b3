"""`coadapt simulate` and `coadapt demo`."""

from __future__ import annotations

import json

from coadapt.cli._common import UsageError, log as _log, task_of as _task


def cmd_simulate(args) -> int:
    import jax

    from coadapt.logs import write_logs
    from coadapt.models import bam
    from coadapt.models.population import sample_alpha
    from coadapt.robots import fixed_robot, follow_robot
    from coadapt.tasks import simulate

    from coadapt.logs import LOG_SUFFIXES, log_suffix as suffix

    task = _task(args)
    if suffix(args.out) not in LOG_SUFFIXES:
        raise UsageError(f"--out {args.out!r}: logs are written as {', '.join(LOG_SUFFIXES)} (by extension)")
    if args.truth and not args.truth.endswith(".json"):
        raise UsageError(f"--truth {args.truth!r}: the truth is written as JSON, use a .json name")
    for flag, value, low in (("--participants", args.participants, 1), ("--sessions", args.sessions, 1), ("--k", args.k, 1),
                             ("--max-steps", args.max_steps if args.max_steps is not None else 1, 1)):
        if value < low:
            raise UsageError(f"{flag} {value}: must be at least {low}")
    if not 0.0 <= args.eps <= 1.0:
        raise UsageError(f"--eps {args.eps}: must lie in [0, 1]")
    if task.name == "place-and-drill":
        return _simulate_demonstrations(args, task)
    if not task.modes:
        raise UsageError(f"--task {task.name}: simulate writes BAM sessions (tasks with modes, e.g. table-carrying) "
                         "and place-and-drill demonstrations; this task has neither")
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


def _simulate_demonstrations(args, task) -> int:
    """Place-and-drill: each participant demonstrates the task ``--sessions`` times as their type."""
    import jax

    from coadapt.logs import write_logs
    from coadapt.tasks import simulate_demonstrations
    from coadapt.tasks.drill import TYPES

    names = [t.strip() for t in args.types.split(",") if t.strip()]
    unknown = sorted(set(names) - set(TYPES))
    if not names or unknown:
        raise UsageError(f"--types {args.types!r}: expected a comma-separated list of {', '.join(TYPES)}")
    if not 0.0 <= args.deviation <= 1.0:
        raise UsageError(f"--deviation {args.deviation}: must lie in [0, 1]")
    types = [names[i % len(names)] for i in range(args.participants)]
    _log(args, f"simulating {args.participants} participants x {args.sessions} demonstrations ({task.name}, types "
               f"{', '.join(names)} in turn, deviation {args.deviation:g}, {args.order} hole orders)")
    sessions, truth = simulate_demonstrations(task, types, jax.random.PRNGKey(args.seed), args.sessions,
                                              deviation=args.deviation, order=args.order, max_steps=args.max_steps)
    write_logs(sessions, args.out)
    if args.truth:
        from coadapt._atomic import atomic_path

        with atomic_path(args.truth) as tmp, open(tmp, "w") as f:
            json.dump({"type": {str(pid): TYPES[int(t)] for pid, t in zip(sessions.participant_ids, truth.type)},
                       "deviation": args.deviation}, f, indent=1)
    _log(args, f"wrote {args.out}")
    return 0


def cmd_demo(args) -> int:
    from coadapt.studies.demo import run_demo

    return run_demo(out_dir=args.out, seed=args.seed, quiet=args.quiet)


def add_parsers(sub, common) -> None:
    """The ``simulate`` and ``demo`` subcommands."""
    p = sub.add_parser("simulate", parents=[common], help="write synthetic session logs")
    p.add_argument("--task", default="table-carrying", help="the task (default: table-carrying)")
    p.add_argument("--participants", type=int, required=True, help="simulated participants")
    p.add_argument("--sessions", type=int, default=3, help="sessions per participant (default 3)")
    p.add_argument("--out", required=True, help="logs file: .csv, .parquet or .jsonl")
    p.add_argument("--alpha-dist", default="uniform", help="uniform | beta:A,B | fixed:V | choice:V1,V2,...")
    p.add_argument("--eps", type=float, default=0.05, help="the simulated people's noise eps (default 0.05)")
    p.add_argument("--k", type=int, default=3, help="the simulated people's BAM history length (default 3)")
    p.add_argument("--robot", choices=["fixed", "follow"], default="fixed", help="the robot they work with (default: fixed)")
    p.add_argument("--max-steps", type=int, default=None, help="step limit per session (default: the task's)")
    p.add_argument("--truth", default=None, help="also write the true alpha (or type) per participant as JSON")
    g = p.add_argument_group("place-and-drill demonstrations (human types)")
    g.add_argument("--types", default="efficient,safe", help="the participants' types, assigned in turn (default: efficient,safe)")
    g.add_argument("--deviation", type=float, default=0.05, help="per-step probability of a random valid joint action (default 0.05)")
    g.add_argument("--order", choices=["random", "per-participant"], default="random",
                   help="hole order: new in each demonstration, or one per participant (default: random)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("demo", parents=[common], help="the main job end to end on built-in data")
    p.add_argument("--out", default="coadapt-demo", help="folder for the figures")
    p.set_defaults(func=cmd_demo)
