"""Property: whatever is done to a valid log file, read_logs returns valid Sessions or raises LogError.

A valid CSV or JSONL file is built from random sessions, then corrupted: columns dropped or
renamed, cells replaced with garbage, empty values or NaN, rows duplicated or deleted, step
values swapped, the file cut mid-line, random bytes written in. Nothing but `LogError`
may come out, and every problem must name the file.
"""

import csv
import io
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coadapt.logs import LogError, Sessions, read_logs
from coadapt.tasks import table_carrying

TASK = table_carrying()
COLUMNS = ["session", "participant", "step", "state", "robot_action", "human_action", "condition", "round"]


@st.composite
def log_rows(draw):
    """Rows of a valid log: a few sessions of a few participants, random labels."""
    num_sessions = draw(st.integers(1, 4))
    rows = []
    for s in range(num_sessions):
        participant = f"p{draw(st.integers(0, 2))}"
        condition = draw(st.sampled_from(["", "fixed", "adaptive"]))
        round_ = draw(st.integers(-1, 3))
        for t in range(draw(st.integers(1, 4))):
            rows.append(
                {
                    "session": f"s{s}",
                    "participant": participant,
                    "step": t,
                    "state": draw(st.sampled_from(TASK.state_labels)),
                    "robot_action": draw(st.sampled_from(TASK.robot_actions)),
                    "human_action": draw(st.sampled_from(TASK.human_actions)),
                    "condition": condition,
                    "round": round_,
                }
            )
    return draw(st.permutations(rows))


garbage = st.one_of(
    st.text(max_size=12),
    st.sampled_from(["", " ", "NaN", "nan", "null", "None", "-1", "1e9", "2.5", "cww", "11", "0", "10", "cw", "\n", '"', ","]),
    st.integers(-5, 50),
    st.floats(allow_nan=True, allow_infinity=True),
    st.none(),
    st.booleans(),
    st.lists(st.integers(), max_size=2),
)


@st.composite
def row_corruption(draw, columns, num_rows):
    kind = draw(st.sampled_from(["drop_column", "rename_column", "cell", "duplicate", "delete", "swap_steps"]))
    if kind in ("drop_column", "rename_column"):
        return (kind, draw(st.sampled_from(columns)), draw(st.text(max_size=8)))
    if kind == "cell":
        return (kind, draw(st.integers(0, num_rows - 1)), draw(st.sampled_from(columns)), draw(garbage))
    return (kind, draw(st.integers(0, num_rows - 1)), draw(st.integers(0, num_rows - 1)))


def apply_row_corruption(rows, columns, op):
    kind = op[0]
    if not rows:
        return rows, columns
    if kind == "drop_column":
        columns = [c for c in columns if c != op[1]]
        rows = [{k: v for k, v in r.items() if k != op[1]} for r in rows]
    elif kind == "rename_column":
        columns = [op[2] if c == op[1] else c for c in columns]
        rows = [{(op[2] if k == op[1] else k): v for k, v in r.items()} for r in rows]
    elif kind == "cell":
        i, column, value = op[1] % len(rows), op[2], op[3]
        rows = [dict(r) for r in rows]
        if column in rows[i]:
            rows[i][column] = value
    elif kind == "duplicate":
        i = op[1] % len(rows)
        rows = rows[: i + 1] + [dict(rows[i])] + rows[i + 1 :]
    elif kind == "delete":
        rows = rows[: op[1] % len(rows)] + rows[op[1] % len(rows) + 1 :]
    elif kind == "swap_steps":
        i, j = op[1] % len(rows), op[2] % len(rows)
        rows = [dict(r) for r in rows]
        if "step" in rows[i] and "step" in rows[j]:
            rows[i]["step"], rows[j]["step"] = rows[j]["step"], rows[i]["step"]
    return rows, columns


def serialise(rows, columns, fmt) -> bytes:
    if fmt == "csv":
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(columns)
        for r in rows:
            writer.writerow(["" if r.get(c) is None else str(r.get(c)) for c in columns])
        return out.getvalue().encode("utf-8", "surrogatepass")
    return "".join(json.dumps(r) + "\n" for r in rows).encode("utf-8", "surrogatepass")


# hypothesis favours small bytes; mix in the ones that break parsers (invalid UTF-8, NUL, BOM, quotes, separators)
some_bytes = st.one_of(
    st.binary(min_size=1, max_size=8),
    st.lists(st.sampled_from([b"\xff", b"\x80", b"\xc3", b"\x00", b"\xef\xbb\xbf", b"\r", b"\n", b'"', b",", b"{", b"["]), min_size=1, max_size=4).map(b"".join),
)
byte_corruption = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1)),
    st.tuples(st.just("insert"), st.floats(0, 1), some_bytes),
    st.tuples(st.just("overwrite"), st.floats(0, 1), some_bytes),
)


def apply_byte_corruption(data: bytes, op) -> bytes:
    at = int(op[1] * len(data))
    if op[0] == "truncate":
        return data[:at]
    if op[0] == "insert":
        return data[:at] + op[2] + data[at:]
    return data[:at] + op[2] + data[at + len(op[2]) :]


def assert_valid(s: Sessions):
    num_sessions, width = s.mask.shape
    assert num_sessions >= 1 and width >= 1
    for name in ("state", "robot_action", "human_action"):
        a = getattr(s, name)
        assert a.shape == (num_sessions, width) and a.dtype == np.int32
        assert (a >= 0).all() and (a[~s.mask] == 0).all()
    assert (s.state < len(s.state_labels)).all()
    assert (s.robot_action < len(s.robot_action_labels)).all()
    assert (s.human_action < len(s.human_action_labels)).all()
    lengths = s.mask.sum(axis=1)
    assert (lengths >= 1).all() and lengths.max() == width
    assert (s.mask == (np.arange(width)[None, :] < lengths[:, None])).all()
    ids = s.session_ids.tolist()
    assert ids == sorted(set(ids)) and len(ids) == num_sessions
    assert s.participant_ids.tolist() == sorted(set(s.participant_ids.tolist()))
    assert s.participant.shape == (num_sessions,) and (s.participant >= 0).all()
    assert (s.participant < len(s.participant_ids)).all()
    assert set(s.participant.tolist()) == set(range(len(s.participant_ids)))
    assert s.condition.shape == (num_sessions,) and s.round.shape == (num_sessions,)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data(), fmt=st.sampled_from(["csv", "jsonl"]))
def test_read_logs_only_raises_log_error(tmp_path, data, fmt):
    rows = data.draw(log_rows(), label="rows")
    columns = list(COLUMNS)
    ops = data.draw(st.lists(row_corruption(columns, len(rows)), max_size=3), label="row ops")
    for op in ops:
        rows, columns = apply_row_corruption(rows, columns, op)
    raw = serialise(rows, columns, fmt)
    byte_ops = data.draw(st.lists(byte_corruption, max_size=2), label="byte ops")
    for op in byte_ops:
        raw = apply_byte_corruption(raw, op)
    path = tmp_path / f"logs.{fmt}"
    path.write_bytes(raw)
    try:
        sessions = read_logs(path, TASK)
    except LogError as err:
        assert err.problems and str(err)
        assert all(p.startswith(str(path)) for p in err.problems), err.problems
        return
    assert_valid(sessions)
    if not ops and not byte_ops:
        assert int(sessions.mask.sum()) == len(rows)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_corrupt_parquet_only_raises_log_error(tmp_path, data):
    """The same for a parquet file: its rows corrupted before writing, its bytes after."""
    rows = data.draw(log_rows(), label="rows")
    columns = list(COLUMNS)
    for op in data.draw(st.lists(row_corruption(columns, len(rows)), max_size=2), label="row ops"):
        rows, columns = apply_row_corruption(rows, columns, op)
    # parquet columns have one type: write every cell as text (None stays null)
    table = pa.table({c: pa.array([None if r.get(c) is None else str(r.get(c)) for r in rows], pa.string()) for c in columns})
    sink = io.BytesIO()
    pq.write_table(table, sink)
    raw = sink.getvalue()
    for op in data.draw(st.lists(byte_corruption, max_size=2), label="byte ops"):
        raw = apply_byte_corruption(raw, op)
    path = tmp_path / "logs.parquet"
    path.write_bytes(raw)
    try:
        sessions = read_logs(path, TASK)
    except LogError as err:
        assert err.problems and all(p.startswith(str(path)) for p in err.problems), err.problems
        return
    assert_valid(sessions)
