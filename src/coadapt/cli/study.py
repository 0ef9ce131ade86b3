"""`coadapt study NAME`: one of the papers' studies in simulation (SPEC section 9)."""

from __future__ import annotations

import json
import sys
import time

from coadapt.cli._common import UsageError, log as _log


def cmd_study(args) -> int:
    from coadapt.studies.registry import STUDIES, run_study, table

    if args.name not in STUDIES:
        raise UsageError(f"unknown study {args.name!r} (expected one of: {', '.join(sorted(STUDIES))})")
    if args.participants is not None and args.participants < 1:
        raise UsageError(f"--participants {args.participants}: must be at least 1")
    _log(args, f"running study {args.name} ...")
    start = time.time()
    result = run_study(args.name, args.participants, args.seed)
    _log(args, f"done in {time.time() - start:.0f} s")
    if args.json:
        json.dump(result, sys.stdout)
        print()
    else:
        print(table(args.name, result))
    return 0


def add_parsers(sub, common) -> None:
    """The ``study`` subcommand."""
    p = sub.add_parser("study", parents=[common], help="run one of the papers' studies in simulation")
    p.add_argument("name", help="the study: mutual-adaptation, oscillation, ...")
    p.add_argument("--participants", type=int, default=None, help="simulated participants (default: the study's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=cmd_study)
