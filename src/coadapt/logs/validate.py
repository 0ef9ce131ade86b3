"""Check session logs against the format of SPEC section 1 and a task's vocabularies.

Every problem is collected, not just the first, as one line
``FILE:ROW: column 'NAME': what is wrong``; see `coadapt.logs._formats` for how rows are
numbered. `validate_logs` returns the lines; `read_logs` raises them as one `LogError`.

When the task gives a validity table (its ``valid`` attribute, bool ``[X, R, H]``), a row
whose joint action is invalid in its state is refused too: on the ``human_action`` column
when no robot action makes the human's valid there, else on the ``robot_action`` column.
"""

from __future__ import annotations

import math
import numbers
import re
from typing import NamedTuple

import numpy as np

from coadapt.errors import InputError
from coadapt.logs import _formats

REQUIRED = ("session", "participant", "step", "state", "robot_action", "human_action")
OPTIONAL = ("condition", "round")
LABEL_COLUMNS = ("state", "robot_action", "human_action")
MAX_SHOWN = 20

_INT = re.compile(r"\s*([+-]?)(\d+)(?:\.0*)?\s*")
_MAX_DIGITS = 18
_ROUND_MAX = 2**31 - 1
_BAD = object()  # marks a cell that has a problem


class LogError(InputError):
    """Session logs that break the format; raised before any work is done.

    Attributes:
      problems: every problem found, one line each (``file:row: column 'c': ...``).

    ``str(error)`` is the problems joined by newlines, the first 20 of them followed by
    ``... and N more`` when there are more.

    Example:
      >>> err = LogError(["a.csv:2: column 'step': missing value", "a.csv:3: column 'step': missing value"])
      >>> print(err)
      a.csv:2: column 'step': missing value
      a.csv:3: column 'step': missing value
      >>> len(err.problems)
      2
    """

    def __init__(self, problems):
        self.problems = [str(p) for p in problems]
        super().__init__(format_problems(self.problems))

    def __reduce__(self):
        return (type(self), (self.problems,))


def format_problems(problems, limit: int = MAX_SHOWN) -> str:
    """The first ``limit`` problems, one per line, then ``... and N more`` if any are left."""
    problems = list(problems)
    lines = problems[:limit]
    if len(problems) > limit:
        lines.append(f"... and {len(problems) - limit} more")
    return "\n".join(lines)


class Record(NamedTuple):
    """One checked row (all fields valid when the logs have no problems)."""

    session: str
    participant: str
    step: int
    state: int
    robot_action: int
    human_action: int
    condition: str
    round: int


def validate_logs(paths, task) -> list[str]:
    """List every problem with session logs, without raising.

    Args:
      paths: a file, a directory (its .csv, .jsonl and .parquet files), or a list of them.
      task: the `Task` whose labels the logs use, or its registered name.

    Returns:
      The problems, one line each as ``file:row: column 'name': message`` (rows numbered
      as a spreadsheet shows them: a CSV header is row 1; a JSONL row is its line number;
      a parquet row is its index + 2, as if saved as CSV). Empty when the logs are valid.

    Example:
      >>> import os, tempfile
      >>> from coadapt.tasks import table_carrying
      >>> tmp = tempfile.TemporaryDirectory()
      >>> path = os.path.join(tmp.name, "logs.csv")
      >>> with open(path, "w") as f:
      ...     _ = f.write("session,participant,step,state,robot_action,human_action\\n"
      ...                 "s1,p1,0,4,cw,cww\\n")
      >>> [p.replace(path, "logs.csv") for p in validate_logs(path, table_carrying())]
      ["logs.csv:2: column 'human_action': unknown label 'cww' for task table-carrying (expected one of: cw, ccw)"]
      >>> tmp.cleanup()
    """
    return check(paths, task)[1]


def check(paths, task) -> tuple[list[Record], list[str]]:
    """Load and check logs. Returns (records in file order, problems in file and row order)."""
    task = require_task(task)
    files, problems = _formats.expand_paths(paths)
    vocab = {
        "state": _Vocab(task.state_labels),
        "robot_action": _Vocab(task.robot_actions),
        "human_action": _Vocab(task.human_actions),
    }
    records: list[Record] = []
    first_file: dict[str, tuple[str, int]] = {}  # session -> (file, row) where it first appears
    for path in files:
        table, file_problems = _formats.load(path)
        found: list[tuple[int, str]] = [(0, p) for p in file_problems]
        if table is not None:
            table_records, table_problems, session_rows = _check_table(table, task.name, vocab, _validity(task))
            found += table_problems
            for session, row in session_rows.items():
                if session in first_file:
                    other, other_row = first_file[session]
                    found.append(
                        (row, f"{path}:{row}: column 'session': session {_show(session)} also appears in {other} (row {other_row}); a session must be in one file")
                    )
                else:
                    first_file[session] = (path, row)
            records += table_records
        found.sort(key=lambda item: item[0])  # stable: file-level first, then by row
        problems += [message for _, message in found]
    return records, problems


def require_task(task):
    """Logs are read against a task object (``coadapt.tasks.get_task(name)``), never a name:
    ``logs`` sits below ``tasks`` in the import order."""
    if isinstance(task, str):
        raise TypeError(f"expected a Task (e.g. coadapt.tasks.get_task({task!r})), got the name {task!r}")
    return task


def _validity(task):
    """The task's joint validity table as bool ``[X, R, H]``, or None (every joint action valid)."""
    valid = getattr(task, "valid", None)
    return None if valid is None else np.asarray(valid, dtype=bool)


class _Vocab:
    def __init__(self, labels):
        self.labels = [str(label) for label in labels]
        self.index = {label: i for i, label in enumerate(self.labels)}

    def expected(self) -> str:
        shown = self.labels[:MAX_SHOWN]
        more = f", ... ({len(self.labels)} labels)" if len(self.labels) > MAX_SHOWN else ""
        return ", ".join(shown) + more


def _show(value, width: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= width else text[: width - 4] + "...'"


def _describe(value) -> str:
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple)):
        return "an array"
    return f"a {type(value).__name__}"


def cell_text(value) -> tuple[str | None, str | None]:
    """A cell as text: (text or None when missing, or an error message)."""
    if value is None:
        return None, None
    if isinstance(value, str):
        stripped = value.strip()
        return (None if stripped == "" or stripped.lower() == "nan" else value), None
    if isinstance(value, bool):
        return None, f"expected a string or integer, got {_describe(value)}"
    if isinstance(value, numbers.Integral):
        return str(int(value)), None
    if isinstance(value, numbers.Real):
        x = float(value)
        if math.isnan(x):
            return None, None
        if x.is_integer():
            return str(int(x)), None
        return repr(x), None
    return None, f"expected a string or integer, got {_describe(value)}"


def parse_integer(text: str) -> int | None:
    """The whole number written in ``text`` ("3", "+3", "3.0"), or None."""
    match = _INT.fullmatch(text)
    if match is None or len(match.group(2).lstrip("0")) > _MAX_DIGITS:
        return None
    return int(match.group(1) + match.group(2))


def _parse_cell(column: str, raw, vocab: dict, task_name: str) -> tuple:
    """One cell's value, or the problem with it: ``(value, None)`` or ``(None, message)``."""
    text, error = cell_text(raw)
    if error is not None:
        return None, error
    if column == "condition":
        return ("" if text is None else text), None
    if column == "round":
        if text is None:
            return -1, None
        number = parse_integer(text)
        if number is None:
            return None, f"not a whole number: {_show(text)}"
        if not -1 <= number <= _ROUND_MAX:
            return None, f"round {number} out of range (0..{_ROUND_MAX}, or -1 for none)"
        return number, None
    if text is None:
        return None, "missing value (empty or NaN)"
    if column == "step":
        number = parse_integer(text)
        if number is None:
            return None, f"step is not a whole number: {_show(text)}"
        return number, None
    if column in LABEL_COLUMNS:
        index = vocab[column].index.get(text)
        if index is None:
            return None, f"unknown label {_show(text)} for task {task_name} (expected one of: {vocab[column].expected()})"
        return index, None
    return text, None


def _invalid_joint_actions(path, rows, values, vocab, task_name, valid) -> list[tuple[int, str]]:
    """``[(row, problem)]`` for the rows whose joint action ``valid [X, R, H]`` refuses."""
    found = []
    names = {column: vocab[column].labels for column in LABEL_COLUMNS}
    for i, (x, r, h) in enumerate(zip(values["state"], values["robot_action"], values["human_action"])):
        if x is _BAD or r is _BAD or h is _BAD or valid[x, r, h]:
            continue
        state, robot, human = names["state"][x], names["robot_action"][r], names["human_action"][h]
        if not valid[x, :, h].any():
            ok = [names["human_action"][a] for a in np.flatnonzero(valid[x].any(axis=0))]
            message = f"column 'human_action': action {_show(human)} is invalid in state {_show(state)}"
        else:
            ok = [names["robot_action"][a] for a in np.flatnonzero(valid[x, :, h])]
            message = f"column 'robot_action': action {_show(robot)} is invalid in state {_show(state)} with human action {_show(human)}"
        valid_here = ", ".join(ok) or "none"
        found.append((rows[i], f"{path}:{rows[i]}: {message} for task {task_name} (valid there: {valid_here})"))
    return found


def _check_table(table: _formats.RawTable, task_name: str, vocab: dict, valid=None):
    """Check one file. Returns (records, [(row, problem)], {session: first row}).

    ``valid``: the task's joint validity table ``[X, R, H]``, or None when all are valid.
    """
    path = table.path
    problems: list[tuple[int, str]] = []
    header = f"{path}:{table.header_row}" if table.header_row is not None else path
    present = set(table.columns)
    missing_columns = [c for c in REQUIRED if c not in present]
    for column in missing_columns:
        names = ", ".join(_show(c, 30) for c in table.columns[:12]) + (", ..." if len(table.columns) > 12 else "")
        problems.append((0, f"{header}: missing column {column!r} (columns: {names or 'none'})"))
    columns = [c for c in REQUIRED + OPTIONAL if c in present]

    rows = table.rows
    num_rows = len(rows)
    values: dict = {}  # column -> [value or _BAD] per row
    for column in columns:
        cache: dict = {}  # labels and ids repeat: parse each distinct cell once
        out = [None] * num_rows
        for i, raw in enumerate(table.values[column]):
            try:
                key = (raw.__class__, raw)
                result = cache.get(key)
            except TypeError:  # unhashable (a JSON array or object)
                key = result = None
            if result is None:
                result = _parse_cell(column, raw, vocab, task_name)
                if key is not None:
                    cache[key] = result
            value, error = result
            if error is None:
                out[i] = value
            else:
                out[i] = _BAD
                problems.append((rows[i], f"{path}:{rows[i]}: column {column!r}: {error}"))
        values[column] = out
    if valid is not None and all(column in values for column in LABEL_COLUMNS):
        problems += _invalid_joint_actions(path, rows, values, vocab, task_name, valid)

    # Group by session (rows whose session id could be read).
    by_session: dict[str, list[int]] = {}
    for i, session in enumerate(values.get("session", ())):
        if session is not _BAD:
            by_session.setdefault(session, []).append(i)
    session_rows = {session: rows[group[0]] for session, group in by_session.items()}
    for session, group in by_session.items():
        name = _show(session)
        for column in ("participant", "condition", "round"):
            if column not in values:
                continue
            first: dict = {}
            for i in group:
                if values[column][i] is not _BAD:
                    first.setdefault(values[column][i], rows[i])
            if len(first) > 1:
                (value0, row0), *others = first.items()
                for value, row in others:
                    if column == "participant":
                        message = f"session {name} is split across participants: {_show(value)} here, {_show(value0)} at row {row0}"
                    else:
                        message = f"session {name} has {column} {_show(value)} here but {_show(value0)} at row {row0}"
                    problems.append((row, f"{path}:{row}: column {column!r}: {message}"))
        if "step" not in values or any(values["step"][i] is _BAD for i in group):
            continue  # a step could not be read; gaps would be guesses
        seen: dict[int, int] = {}
        for step, row in sorted((values["step"][i], rows[i]) for i in group):
            if step in seen:
                problems.append((row, f"{path}:{row}: column 'step': duplicate step {step} in session {name} (also at row {seen[step]})"))
            else:
                seen[step] = row
        unique = list(seen.items())
        step0, row0 = unique[0]
        if step0 != 0:
            problems.append((row0, f"{path}:{row0}: column 'step': session {name} starts at step {step0}, not 0"))
        for (prev, _), (step, row) in zip(unique, unique[1:]):
            if step != prev + 1:
                gap = f"{prev + 1}" if step == prev + 2 else f"{prev + 1}..{step - 1}"
                problems.append((row, f"{path}:{row}: column 'step': session {name} jumps from step {prev} to {step} (missing {gap})"))

    records = []
    if not missing_columns:
        condition = values.get("condition", [""] * num_rows)
        round_ = values.get("round", [-1] * num_rows)
        for record in zip(*(values[c] for c in REQUIRED), condition, round_):
            if _BAD not in record:
                records.append(Record(*record))
    return records, problems, session_rows
