"""Read and write session logs (SPEC section 1) as CSV, JSONL or Parquet.

The format is chosen by the file extension. `read_logs` checks everything first (see
`coadapt.logs.validate`) and raises one `LogError` that lists every problem; `write_logs`
writes atomically and its files read back into the same `Sessions`.
"""

from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

from coadapt._atomic import atomic_path
from coadapt.logs import _formats
from coadapt.logs.fast import fast_read
from coadapt.logs.sessions import Sessions
from coadapt.logs.validate import LogError, Record, cell_text, check, parse_integer, require_task

__all__ = ["count_rows", "read_logs", "write_logs"]


def read_logs(paths, task) -> Sessions:
    """Read session logs into padded arrays, refusing bad input before any work.

    Columns (SPEC section 1): ``session``, ``participant``, ``step``, ``state``,
    ``robot_action``, ``human_action``; optional ``condition`` and ``round``; any other
    column is ignored. Rows may come in any order: sessions are sorted by id and steps
    by number, and steps must be ``0, 1, 2, ...`` within each session. Labels are
    compared as text, so a state written as the integer ``4`` or the string ``"4"`` is
    the label ``"4"``. An empty cell, ``NaN`` (any case) or JSON ``null`` is a missing
    value: an error in the required columns, "absent" in ``condition`` ("") and
    ``round`` (-1). In CSV, rows whose cells are all empty are skipped.

    Args:
      paths: a ``.csv``, ``.jsonl`` or ``.parquet`` file, a directory (its files with
        those extensions, by name, not recursive), or a list of files and directories;
        all are concatenated. A session must lie in one file.
      task: the `Task` whose labels the logs use, or its registered name.

    Returns:
      `Sessions` with S sessions (sorted ids), padded to T = the longest session; padded
      entries are 0 and ``mask`` is False there.

    Raises:
      LogError: listing every problem as ``file:row: column 'name': message``, rows
        numbered as a spreadsheet shows them (a CSV header is row 1, its first data row
        row 2; a JSONL row is its line number; a parquet row is its index + 2, as if the
        file were saved as CSV).

    Example:
      >>> import os, tempfile
      >>> from coadapt.tasks import table_carrying
      >>> tmp = tempfile.TemporaryDirectory()
      >>> path = os.path.join(tmp.name, "logs.csv")
      >>> with open(path, "w") as f:
      ...     _ = f.write("session,participant,step,state,robot_action,human_action\\n"
      ...                 "s1,p1,1,4,cw,cw\\n"
      ...                 "s1,p1,0,4,cw,ccw\\n")
      >>> sessions = read_logs(path, table_carrying())
      >>> sessions.state.tolist(), sessions.human_action.tolist(), sessions.session_ids.tolist()
      ([[4, 4]], [[1, 0]], ['s1'])
      >>> tmp.cleanup()
    """
    sessions = fast_read(paths, task)  # valid logs at array speed; None: the exact checker explains
    if sessions is not None:
        return sessions
    records, problems = check(paths, task)
    if problems:
        raise LogError(problems)
    return _to_sessions(records, _task_labels(task))


def _task_labels(task):
    task = require_task(task)
    return tuple(task.state_labels), tuple(task.robot_actions), tuple(task.human_actions)


def _to_sessions(records: list[Record], labels) -> Sessions:
    records = sorted(records, key=lambda r: (r.session, r.step))
    session_ids = sorted({r.session for r in records})
    participant_ids = sorted({r.participant for r in records})
    s_index = {s: i for i, s in enumerate(session_ids)}
    p_index = {p: i for i, p in enumerate(participant_ids)}
    num_sessions = len(session_ids)
    lengths = np.zeros(num_sessions, dtype=np.int64)
    for r in records:
        lengths[s_index[r.session]] += 1
    width = int(lengths.max()) if num_sessions else 0
    state = np.zeros((num_sessions, width), dtype=np.int32)  # [S, T]
    robot = np.zeros((num_sessions, width), dtype=np.int32)  # [S, T]
    human = np.zeros((num_sessions, width), dtype=np.int32)  # [S, T]
    participant = np.zeros(num_sessions, dtype=np.int32)  # [S]
    condition = [""] * num_sessions
    rounds = np.full(num_sessions, -1, dtype=np.int32)  # [S]
    for r in records:
        s = s_index[r.session]
        state[s, r.step] = r.state
        robot[s, r.step] = r.robot_action
        human[s, r.step] = r.human_action
        participant[s] = p_index[r.participant]
        condition[s] = r.condition
        rounds[s] = r.round
    state_labels, robot_labels, human_labels = labels
    return Sessions(
        state=state,
        robot_action=robot,
        human_action=human,
        mask=np.arange(width)[None, :] < lengths[:, None],
        participant=participant,
        session_ids=np.array(session_ids, dtype=str),
        participant_ids=np.array(participant_ids, dtype=str),
        state_labels=state_labels,
        robot_action_labels=robot_labels,
        human_action_labels=human_labels,
        condition=np.array(condition, dtype=str),
        round=rounds,
    )


def write_logs(sessions: Sessions, path) -> None:
    """Write `Sessions` as a log file (CSV, JSONL or Parquet, by extension), atomically.

    One row per real step, sorted by session then step, with the columns of SPEC section
    1; ``condition`` is written when some session has one (not "") and ``round`` when
    some session has one (not -1). States are written as the task's labels: as integers
    in JSONL and Parquet when every state label is an integer (table-carrying), else as
    strings. The file is written to a temporary file in the same directory and then
    renamed over ``path``, so an interrupted write leaves no partial file.

    ``read_logs`` reads the file back into equal `Sessions` when ``sessions`` is in the
    form it returns: ids sorted, every participant with a session, padding 0 and padded
    to the longest session.

    Args:
      sessions: the sessions; each needs at least one step, its mask a prefix of True.
      path: where to write; the extension picks the format.

    Raises:
      ValueError: for an unknown extension or sessions that logs cannot represent.

    Example:
      >>> import os, tempfile
      >>> import numpy as np
      >>> from coadapt.logs import read_logs, sessions_from_arrays
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> s = sessions_from_arrays([[4, 4, 5]], [[0, 0, 0]], [[1, 0, 0]], [[True, True, False]], [0], task)
      >>> tmp = tempfile.TemporaryDirectory()
      >>> path = os.path.join(tmp.name, "logs.parquet")
      >>> write_logs(s, path)
      >>> back = read_logs(path, task)
      >>> back.state.tolist(), back.mask.tolist(), back.session_ids.tolist()
      ([[4, 4]], [[True, True]], ['p0000-s01'])
      >>> tmp.cleanup()
    """
    path = os.fspath(path)
    kind = _formats.suffix(path)
    if kind not in _formats.LOG_SUFFIXES:
        raise ValueError(f"{path}: unsupported file type {kind or '(none)'!r} (expected one of: {', '.join(_formats.LOG_SUFFIXES)})")
    columns = _columns(sessions)
    write = {".csv": _write_csv, ".jsonl": _write_jsonl}.get(kind, _write_parquet)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        write(f, columns)


def _columns(sessions: Sessions) -> dict:
    """The log columns of ``sessions`` (one entry per real step), after checking them."""
    mask = np.asarray(sessions.mask, dtype=bool)
    num_sessions, width = mask.shape
    lengths = mask.sum(axis=1)
    session_ids = [str(s) for s in np.asarray(sessions.session_ids).reshape(-1)]
    participant_ids = [str(p) for p in np.asarray(sessions.participant_ids).reshape(-1)]
    participant = np.asarray(sessions.participant).reshape(-1)
    condition = np.asarray(sessions.condition).reshape(-1)
    rounds = np.asarray(sessions.round).reshape(-1)
    problems = []
    if len(session_ids) != num_sessions or len(participant) != num_sessions:
        problems.append(f"{num_sessions} sessions in mask but {len(session_ids)} session ids and {len(participant)} participant indices")
    if len(condition) != num_sessions or len(rounds) != num_sessions:
        problems.append(f"{num_sessions} sessions but {len(condition)} conditions and {len(rounds)} rounds")
    if problems:
        raise ValueError("cannot write sessions: " + "; ".join(problems))
    if len(set(session_ids)) != len(session_ids):
        problems.append("session ids are not unique")
    for kind, ids in (("session", session_ids), ("participant", participant_ids)):
        for i in ids:
            if cell_text(i)[0] is None:
                problems.append(f"{kind} id {i!r} would read back as a missing value")
    for c in condition:
        if c != "" and cell_text(str(c))[0] is None:
            problems.append(f"condition {str(c)!r} would read back as empty")
    if not np.all(mask == (np.arange(width)[None, :] < lengths[:, None])):
        problems.append("a session's mask is not True on a prefix of steps")
    for s in np.flatnonzero(lengths == 0):
        problems.append(f"session {session_ids[s]!r} has no steps")
    if num_sessions and (participant.min() < 0 or participant.max() >= len(participant_ids)):
        problems.append("participant index out of range")
    vocab = {
        "state": tuple(sessions.state_labels),
        "robot_action": tuple(sessions.robot_action_labels),
        "human_action": tuple(sessions.human_action_labels),
    }
    values = {}
    for name in vocab:
        v = np.asarray(getattr(sessions, name))[mask]
        if v.size and (v.min() < 0 or v.max() >= len(vocab[name])):
            problems.append(f"{name} index out of range (0..{len(vocab[name]) - 1})")
        values[name] = v
    if problems:
        raise ValueError("cannot write sessions: " + "; ".join(problems))

    rows_s = np.repeat(np.arange(num_sessions), lengths)
    columns = {
        "session": [session_ids[s] for s in rows_s],
        "participant": [participant_ids[participant[s]] for s in rows_s],
        "step": [t for n in lengths for t in range(int(n))],
        "state": _label_values(vocab["state"], values["state"]),
        "robot_action": [str(vocab["robot_action"][i]) for i in values["robot_action"]],
        "human_action": [str(vocab["human_action"][i]) for i in values["human_action"]],
    }
    if any(str(c) != "" for c in condition):
        columns["condition"] = [str(condition[s]) for s in rows_s]
    if np.any(rounds != -1):
        columns["round"] = [int(rounds[s]) for s in rows_s]
    return columns


def _label_values(labels, index) -> list:
    """Labels of ``index``: ints when every label is an integer's canonical text, else str."""
    labels = [str(label) for label in labels]
    as_int = [parse_integer(label) for label in labels]
    if all(n is not None and str(n) == label for n, label in zip(as_int, labels)):
        return [as_int[i] for i in index]
    return [labels[i] for i in index]


def _write_csv(f, columns: dict) -> None:
    text = io.TextIOWrapper(f, encoding="utf-8", newline="", write_through=True)
    try:
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(list(columns))
        writer.writerows(zip(*columns.values()))
        text.flush()
    finally:
        text.detach()  # leave ``f`` open for the caller to close


def _write_jsonl(f, columns: dict) -> None:
    names = list(columns)
    for row in zip(*columns.values()):
        f.write((json.dumps(dict(zip(names, row)), ensure_ascii=False) + "\n").encode("utf-8"))


def _write_parquet(f, columns: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {"step": pa.int64(), "round": pa.int64()}
    arrays = {}
    for name, values in columns.items():
        if name in types:
            arrays[name] = pa.array(values, type=types[name])
        elif name == "state" and values and isinstance(values[0], int):
            arrays[name] = pa.array(values, type=pa.int64())
        else:
            arrays[name] = pa.array(values, type=pa.string())
    pq.write_table(pa.table(arrays), f)


def count_rows(paths) -> int:
    """Rows in log files without reading them: parquet metadata, newlines in text files.

    An upper bound on the logged steps (a CSV's header and blank lines count too), for
    refusing before reading logs too large to fit (`coadapt.inference.output.check_rows`).
    Files that cannot be read count 0: `read_logs` explains them.

    Example:
      >>> import tempfile, os
      >>> path = os.path.join(tempfile.mkdtemp(), "logs.csv")
      >>> with open(path, "w") as f:
      ...     _ = f.write("session,participant\\ns1,p1\\ns1,p1\\n")
      >>> count_rows(path)
      3
    """
    files, _ = _formats.expand_paths(paths)
    total = 0
    for path in files:
        try:
            if _formats.suffix(path) == ".parquet":
                import pyarrow.parquet as pq

                total += pq.ParquetFile(path).metadata.num_rows
            else:
                with open(path, "rb") as f:
                    total += sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 24), b""))
        except Exception:  # noqa: BLE001 - unreadable files are the reader's to explain
            continue
    return total
