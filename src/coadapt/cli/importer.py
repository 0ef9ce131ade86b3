"""`coadapt import`: third-party human data as session logs (SPEC section 1).

``coadapt import overcooked --split train|test [--layout L] --out OUT [--format csv|jsonl|parquet]``
writes the Overcooked human-human trials (`coadapt.tasks.overcooked`; docs/human_data.md):

* with ``--layout L``: ``OUT`` is one log file of task ``overcooked-L``, its format chosen by
  its extension (``.csv``, ``.jsonl``, ``.parquet``), as ``coadapt simulate --out`` does;
* without: ``OUT`` is a directory that gets one file per layout, ``OUT/<layout>.<format>``
  (``--format``, default ``csv``), each for task ``overcooked-<layout>``.

Everything is checked and every layout's sessions are built before the first file is
written; each file is written atomically.
"""

from __future__ import annotations

import os

from coadapt.cli._common import UsageError, log as _log

FORMATS = ("csv", "jsonl", "parquet")


def _targets(args) -> dict:
    """``{layout: path}`` to write, after checking the options (nothing read yet)."""
    from coadapt.logs import LOG_SUFFIXES, log_suffix
    from coadapt.tasks.overcooked import LAYOUTS, resolve_layout

    if args.layout is not None:
        layout = resolve_layout(args.layout)
        if args.format is not None:
            raise UsageError(f"--format {args.format}: with --layout the --out extension picks the format")
        if log_suffix(args.out) not in LOG_SUFFIXES:
            raise UsageError(f"--out {args.out!r}: with --layout, logs are written as {', '.join(LOG_SUFFIXES)} "
                             "(by extension)")
        if os.path.isdir(args.out):
            raise UsageError(f"--out {args.out!r} is a directory; with --layout it names a log file")
        return {layout: args.out}
    if log_suffix(args.out) in LOG_SUFFIXES:
        raise UsageError(f"--out {args.out!r}: without --layout, --out is a directory that gets one <layout>.csv "
                         "per layout (--format for another format); give --layout L to write one file")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise UsageError(f"--out {args.out!r} exists and is not a directory")
    suffix = args.format or "csv"
    return {layout: os.path.join(args.out, f"{layout}.{suffix}") for layout in LAYOUTS}


def cmd_import_overcooked(args) -> int:
    from coadapt.logs import write_logs
    from coadapt.tasks.overcooked import data_path, load_trials, overcooked_sessions

    targets = _targets(args)
    path = data_path(args.split)
    _log(args, f"reading the Overcooked {args.split} trials ({path})")
    trials = load_trials(args.split)
    sessions = {}
    for layout in targets:
        sessions.update(overcooked_sessions(args.split, layout, trials=trials))
    for layout, out in targets.items():
        write_logs(sessions[layout], out)
        logs = sessions[layout]
        _log(args, f"wrote {out}: task overcooked-{layout}, {logs.num_sessions} sessions "
                   f"({logs.num_sessions // 2} trials x 2 players), {int(logs.lengths.sum())} steps")
    return 0


def add_parsers(sub, common) -> None:
    """The ``import`` subcommand and its sources (``overcooked``)."""
    p = sub.add_parser("import", help="write third-party human data as session logs")
    sources = p.add_subparsers(dest="source", required=True, metavar="SOURCE")
    o = sources.add_parser("overcooked", parents=[common],
                           help="the human-human Overcooked trials of Carroll et al. (2019), from overcooked-ai 1.1.0",
                           description="Write the Overcooked human-human trials (installed with "
                                       "`pip install --no-deps overcooked-ai==1.1.0`) as session logs of the "
                                       "tasks overcooked-<layout>; see docs/human_data.md.")
    o.add_argument("--split", choices=["train", "test"], required=True, help="the data's train or test trials")
    o.add_argument("--layout", default=None,
                   help="one layout (cramped_room, asymmetric_advantages, coordination_ring, random0 or "
                        "forced_coordination, random3 or counter_circuit); default: every layout")
    o.add_argument("--out", required=True,
                   help="with --layout: a log file (.csv, .jsonl, .parquet); without: a directory for <layout>.<format>")
    o.add_argument("--format", choices=FORMATS, default=None,
                   help="without --layout: the files' format (default csv)")
    o.set_defaults(func=cmd_import_overcooked)
