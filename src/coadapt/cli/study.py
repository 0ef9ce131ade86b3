"""`coadapt study NAME`: one of the papers' studies in simulation (SPEC section 9)."""

from __future__ import annotations

import json
import sys
import time

from coadapt.cli._common import UsageError, log as _log

MEASURES = ("goal1_share", "share", "mean")  # the figure of a cell, by study


def cmd_study(args) -> int:
    from coadapt.studies.registry import STUDIES, run_study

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


def table(name: str, result: dict) -> str:
    """The study's cells beside the paper's figures, one row per cell.

    The cells are the block whose keys hold the paper's (``robots``, ``misread``, ``similarity``).

    Example:
      >>> print(table("x", {"misread": {"1": {"share": 0.4, "ci95": [0.3, 0.5]}}, "paper": {"1": 0.23}}))
      x                   study  95% interval      paper
      1                   0.400  [0.300, 0.500]    0.230
    """
    paper = result.get("paper", {})
    block = next((v for k, v in result.items() if k != "paper" and isinstance(v, dict) and set(paper) <= set(v)), {})
    lines = [f"{name:<18} {'study':>6}  {'95% interval':<16} {'paper':>6}"]
    for cell, values in block.items():
        figure = next((values[m] for m in MEASURES if m in values), float("nan"))
        lo, hi = values.get("ci95", (float("nan"), float("nan")))
        ref = f"{paper[cell]:.3f}" if cell in paper else "-"
        interval = f"[{lo:.3f}, {hi:.3f}]"
        lines.append(f"{cell:<18} {figure:6.3f}  {interval:<16} {ref:>6}")
    return "\n".join(lines)


def add_parsers(sub, common) -> None:
    """The ``study`` subcommand."""
    p = sub.add_parser("study", parents=[common], help="run one of the papers' studies in simulation")
    p.add_argument("name", help="the study: mutual-adaptation, oscillation, ...")
    p.add_argument("--participants", type=int, default=None, help="simulated participants (default: the study's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=cmd_study)
