"""Read valid session logs at array speed; anything doubtful goes to the exact checker.

`coadapt.logs.validate` checks every cell in Python, which reads 3.5 million rows (100,000
participants) in about 30 s. Almost every cell repeats (labels, ids, step numbers), so this
reader parses each *distinct* raw value of a column once, with the checker's own
`validate._parse_cell`, and maps the results back to the rows with integer codes (Arrow's
``dictionary_encode`` for parquet, ``pandas.factorize`` for text). The per-session rules
(one participant, condition and round per session; steps ``0, 1, 2, ...``; a session in
one file; joint actions valid in their state) are checked as sorted-array comparisons.

It never explains a problem: at the first doubt it returns ``None`` and `read_logs` runs
the exact checker, which lists every problem with its file and row. So both paths accept
the same files and give the same `Sessions`; tests compare them.

Letters: R rows of a file, V distinct values of a column, S sessions, T steps.
"""

from __future__ import annotations

import numpy as np

from coadapt.logs import _formats
from coadapt.logs.sessions import Sessions
from coadapt.logs.validate import LABEL_COLUMNS, OPTIONAL, REQUIRED, _parse_cell, _Vocab, _validity, require_task

_TEXT = ("session", "participant", "condition")


def fast_read(paths, task):
    """`Sessions` of valid logs, or ``None`` when anything would need a message.

    Example:
      >>> import os, tempfile
      >>> from coadapt.tasks import table_carrying
      >>> tmp = tempfile.TemporaryDirectory()
      >>> path = os.path.join(tmp.name, "logs.csv")
      >>> with open(path, "w") as f:
      ...     _ = f.write("session,participant,step,state,robot_action,human_action\\n"
      ...                 "s1,p1,1,4,cw,cw\\ns1,p1,0,4,cw,ccw\\n")
      >>> fast_read(path, table_carrying()).human_action.tolist()
      [[1, 0]]
      >>> with open(path, "a") as f:
      ...     _ = f.write("s1,p1,3,4,cw,ccw\\n")        # a gap in the steps: the checker explains it
      >>> fast_read(path, table_carrying()) is None
      True
      >>> tmp.cleanup()
    """
    task = require_task(task)
    files, problems = _formats.expand_paths(paths)
    if problems or not files:
        return None
    vocab = {"state": _Vocab(task.state_labels), "robot_action": _Vocab(task.robot_actions),
             "human_action": _Vocab(task.human_actions)}
    valid = _validity(task)
    parts = []
    for path in files:
        part = _read_file(path, vocab, task.name, valid)
        if part is None:
            return None
        parts.append(part)
    return _assemble(parts, task)


def _read_file(path, vocab, task_name, valid):
    """One file's checked columns, sorted by (session, step), or None."""
    encoded = _encode_parquet(path) if _formats.suffix(path) == ".parquet" else _encode_table(path)
    if encoded is None or any(c not in encoded for c in REQUIRED):
        return None
    values = {}
    for column in REQUIRED + OPTIONAL:
        if column not in encoded:
            continue
        codes, uniques = encoded[column]
        parsed = []
        for raw in list(uniques) + [None]:  # code -1 (a missing cell) reads the last entry
            value, error = _parse_cell(column, raw, vocab, task_name)
            if error is not None and raw is not None:
                return None
            parsed.append(None if error is not None else value)
        if column in _TEXT:  # distinct raw cells can read as the same text ("1" and 1)
            text = np.asarray(parsed[:-1] + [""], dtype=object)
            ids, inverse = np.unique(text, return_inverse=True)
            if parsed[-1] is None and (codes < 0).any():
                return None
            values[column] = (ids, inverse[codes])
        else:
            table = np.asarray([-(2**62) if v is None else v for v in parsed], dtype=np.int64)
            column_values = table[codes]
            if (column_values == -(2**62)).any():
                return None
            values[column] = column_values
    if valid is not None and not valid[values["state"], values["robot_action"], values["human_action"]].all():
        return None
    session_ids, session = values["session"]
    order = np.lexsort((values["step"], session))
    session = session[order]
    start = np.flatnonzero(np.r_[True, session[1:] != session[:-1]])
    group = np.cumsum(np.r_[True, session[1:] != session[:-1]]) - 1
    if not (values["step"][order] == np.arange(len(order)) - start[group]).all():
        return None  # a session not numbered 0, 1, 2, ...
    per_session = {}
    for column in ("participant", "condition", "round"):
        if column not in values:
            continue
        ids, codes = values[column] if column in _TEXT else (None, values[column])
        codes = codes[order]
        if not (codes == codes[start][group]).all():
            return None  # a session split across participants, conditions or rounds
        per_session[column] = codes[start] if ids is None else ids[codes[start]]
    lengths = np.diff(np.r_[start, len(order)])
    return {"session": session_ids[session[start]], "lengths": lengths, "step": values["step"][order], **per_session,
            **{c: values[c][order] for c in LABEL_COLUMNS}}


def _encode_parquet(path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
        names = list(table.column_names)
        if len(set(names)) != len(names) or table.num_rows == 0:
            return None
        out = {}
        for column in REQUIRED + OPTIONAL:
            if column not in names:
                continue
            encoded = table.column(column).combine_chunks().dictionary_encode()
            if isinstance(encoded, pa.ChunkedArray):
                encoded = encoded.combine_chunks()
            codes = encoded.indices.fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64)
            out[column] = (codes, encoded.dictionary.to_pylist())
        return out
    except Exception:  # noqa: BLE001 - any trouble: the exact reader explains it
        return None


def _encode_table(path):
    import pandas as pd

    table, problems = _formats.load(path)
    if table is None or problems:
        return None
    out = {}
    for column in REQUIRED + OPTIONAL:
        if column not in table.values:
            continue
        raw = table.values[column]
        if set(map(type, raw)) <= {str, type(None)}:
            codes, uniques = pd.factorize(np.asarray(raw, dtype=object), use_na_sentinel=True)
            out[column] = (np.asarray(codes, np.int64), list(uniques))
        else:  # JSON numbers, booleans, arrays: keyed by type too, as the checker's cache is (True is not 1)
            index, uniques, codes = {}, [], np.empty(len(raw), np.int64)
            for i, value in enumerate(raw):
                try:
                    key = (value.__class__, value)
                    code = index.get(key)
                except TypeError:
                    return None
                if code is None:
                    code = index[key] = len(uniques)
                    uniques.append(value)
                codes[i] = -1 if value is None else code
            out[column] = (codes, uniques)
    return out


def _assemble(parts, task) -> Sessions:
    ids = np.concatenate([p["session"] for p in parts])
    if len(np.unique(ids)) != len(ids):
        return None  # a session in two files
    order = np.argsort(ids, kind="stable")
    session_ids = ids[order]
    lengths = np.concatenate([p["lengths"] for p in parts])[order]
    num_s, width = len(session_ids), int(lengths.max())
    rank = np.empty(num_s, np.int64)
    rank[order] = np.arange(num_s)
    rows_session = np.repeat(rank, np.concatenate([p["lengths"] for p in parts]))  # rows in file, then (session, step) order
    rows_step = np.concatenate([p["step"] for p in parts])
    arrays = {}
    for column in LABEL_COLUMNS:
        a = np.zeros((num_s, width), np.int32)
        a[rows_session, rows_step] = np.concatenate([p[column] for p in parts])
        arrays[column] = a
    people = np.concatenate([p["participant"] for p in parts])[order]
    participant_ids, participant = np.unique(people, return_inverse=True)
    condition = _merge(parts, "condition", "", order)
    rounds = _merge(parts, "round", -1, order)
    return Sessions(
        state=arrays["state"], robot_action=arrays["robot_action"], human_action=arrays["human_action"],
        mask=np.arange(width)[None, :] < lengths[:, None], participant=participant.astype(np.int32),
        session_ids=np.array(session_ids.tolist(), dtype=str), participant_ids=np.array(participant_ids.tolist(), dtype=str),
        state_labels=tuple(task.state_labels), robot_action_labels=tuple(task.robot_actions),
        human_action_labels=tuple(task.human_actions), condition=np.array(condition.tolist(), dtype=str),
        round=np.asarray(rounds, np.int32))


def _merge(parts, column, absent, order):
    """A per-session optional column over files that may lack it."""
    blocks = [p[column] if column in p else np.full(len(p["lengths"]), absent, dtype=object if absent == "" else np.int64)
              for p in parts]
    return np.concatenate(blocks)[order]
