"""Helpers shared by the subcommands: usage errors, progress lines, tasks and logs."""

from __future__ import annotations

import sys


class UsageError(ValueError):
    """Bad input from the user: exit code 2."""


def log(args, message: str) -> None:
    if not getattr(args, "quiet", False):
        print(message, file=sys.stderr, flush=True)


def floats(text: str, what: str) -> tuple:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def task_of(args):
    from coadapt.tasks import get_task

    try:
        return get_task(args.task)
    except KeyError as e:
        raise UsageError(str(e.args[0])) from None


def read_logs(paths, task):
    from coadapt.logs import LogError, read_logs as _read

    try:
        return _read(paths, task)
    except LogError as e:
        raise UsageError(str(e)) from None


def alpha_grid(text, option: str = "--alpha-grid") -> tuple:
    """Parse an alpha grid: increasing, distinct values in [0, 1]; None gives the paper's grid."""
    from coadapt.models.bam import DEFAULT_ALPHA_GRID, check_alpha_grid

    if text is None:
        return tuple(DEFAULT_ALPHA_GRID)
    grid = floats(text, option)
    problem = check_alpha_grid(grid)
    if problem:
        raise UsageError(f"{option} {text!r}: {problem}")
    return grid
