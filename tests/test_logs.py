"""Session logs: round trips in every format, and one exact message per kind of bad input."""

import doctest
import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import coadapt.logs
import coadapt.logs.io
import coadapt.logs.validate
from coadapt.logs import LogError, Sessions, read_logs, sessions_from_arrays, validate_logs, write_logs
from coadapt.tasks import table_carrying

TASK = table_carrying()
HEADER = "session,participant,step,state,robot_action,human_action"
FORMATS = ["csv", "jsonl", "parquet"]


def make_sessions(rng, lengths=(3, 1, 5, 2), num_participants=3, condition=True, rounds=True):
    """Canonical `Sessions` (as read_logs returns them): random labels, different lengths."""
    num_sessions, width = len(lengths), max(lengths)
    mask = np.arange(width)[None, :] < np.asarray(lengths)[:, None]
    state = rng.integers(0, TASK.num_states, size=mask.shape) * mask
    robot = rng.integers(0, 2, size=mask.shape) * mask
    human = rng.integers(0, 2, size=mask.shape) * mask
    participant = np.arange(num_sessions) % num_participants
    return sessions_from_arrays(
        state,
        robot,
        human,
        mask,
        participant,
        TASK,
        session_ids=[f"s{i:02d}" for i in range(num_sessions)],  # sorted, as read_logs returns them
        condition=[["fixed", "adaptive"][i % 2] for i in range(num_sessions)] if condition else None,
        round=np.arange(num_sessions) % 2 if rounds else None,
    )


def assert_sessions_equal(a: Sessions, b: Sessions):
    assert a._fields == b._fields
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, tuple):
            assert tuple(x) == tuple(y), name
        else:
            x, y = np.asarray(x), np.asarray(y)
            assert x.shape == y.shape, name
            assert x.tolist() == y.tolist(), name
            if x.dtype.kind in "iub":
                assert x.dtype == y.dtype, name


def write_csv(path, *rows, header=HEADER):
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def good_rows(session="s1", participant="p1", n=3, start=4):
    return [f"{session},{participant},{t},{start},cw,ccw" for t in range(n)]


def problems_of(paths, task=TASK):
    with pytest.raises(LogError) as info:
        read_logs(paths, task)
    assert info.value.problems == validate_logs(paths, task)
    return info.value.problems


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("optional", [True, False])
def test_round_trip(tmp_path, rng, fmt, optional):
    sessions = make_sessions(rng, condition=optional, rounds=optional)
    path = tmp_path / f"logs.{fmt}"
    write_logs(sessions, path)
    back = read_logs(path, TASK)
    assert_sessions_equal(back, sessions)
    assert back.lengths.tolist() == [3, 1, 5, 2]
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir()), "temporary file left behind"


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_writes_optional_columns_only_when_present(tmp_path, rng, fmt):
    path = tmp_path / f"logs.{fmt}"
    write_logs(make_sessions(rng, condition=False, rounds=False), path)
    first = read_logs(path, TASK)
    assert first.condition.tolist() == [""] * 4 and first.round.tolist() == [-1] * 4
    if fmt == "csv":
        assert path.read_text().splitlines()[0] == HEADER
    write_logs(make_sessions(rng), path)  # overwrite in place
    assert read_logs(path, TASK).condition.tolist() == ["fixed", "adaptive", "fixed", "adaptive"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_states_are_written_as_the_natural_type(tmp_path, rng, fmt):
    path = tmp_path / f"logs.{fmt}"
    write_logs(make_sessions(rng), path)
    if fmt == "jsonl":
        first = json.loads(path.read_text().splitlines()[0])
        assert isinstance(first["state"], int) and isinstance(first["step"], int)
        assert isinstance(first["robot_action"], str)
    elif fmt == "parquet":
        schema = pq.read_schema(path)
        assert schema.field("state").type == pa.int64()
        assert schema.field("session").type == pa.string()


def test_round_trip_with_string_state_labels(tmp_path, rng):
    """A task whose states are not integers is written and read as strings."""
    task = TASK._replace(name="lettered", state_labels=tuple("abcdefghijk"))
    base = make_sessions(rng)
    sessions = base._replace(state_labels=task.state_labels)
    for fmt in FORMATS:
        path = tmp_path / f"logs.{fmt}"
        write_logs(sessions, path)
        assert_sessions_equal(read_logs(path, task), sessions)


@pytest.mark.parametrize("fmt", FORMATS)
def test_rows_in_any_order(tmp_path, rng, fmt):
    sessions = make_sessions(rng, lengths=(4, 2, 6, 1, 3))
    path = tmp_path / f"logs.{fmt}"
    write_logs(sessions, path)
    if fmt == "parquet":
        table = pq.read_table(path)
        pq.write_table(table.take(pa.array(rng.permutation(table.num_rows))), path)
    else:
        lines = path.read_text().splitlines()
        header, rows = (lines[:1], lines[1:]) if fmt == "csv" else ([], lines)
        rng.shuffle(rows)
        path.write_text("\n".join(header + rows) + "\n")
    assert_sessions_equal(read_logs(path, TASK), sessions)


def test_directory_and_file_list_are_concatenated(tmp_path, rng):
    sessions = make_sessions(rng, lengths=(2, 3, 1, 4, 2, 5))
    # split the sessions over three files of three formats
    full = tmp_path / "all.csv"
    write_logs(sessions, full)
    header, *rows = full.read_text().splitlines()
    full.unlink()
    by_session = {}
    for row in rows:
        by_session.setdefault(row.split(",")[0], []).append(row)
    ids = sorted(by_session)
    logs = tmp_path / "logs"
    logs.mkdir()
    write_csv(logs / "a.csv", *by_session[ids[0]], *by_session[ids[1]], header=header)
    part = read_logs(logs / "a.csv", TASK)
    write_logs(part, logs / "a.csv")
    rest = {i: by_session[i] for i in ids[2:]}
    # b.jsonl gets sessions 2-3, c.parquet sessions 4-5 (through read/write of CSV pieces)
    for name, chunk in (("b.jsonl", ids[2:4]), ("c.parquet", ids[4:])):
        piece = tmp_path / f"{name}.csv"
        write_csv(piece, *[r for i in chunk for r in rest[i]], header=header)
        write_logs(read_logs(piece, TASK), logs / name)
        piece.unlink()
    (logs / "README.txt").write_text("not a log")
    (logs / ".hidden.csv").write_text("garbage")
    assert_sessions_equal(read_logs(logs, TASK), sessions)
    files = [logs / "c.parquet", logs / "a.csv", logs / "b.jsonl"]
    assert_sessions_equal(read_logs(files, TASK), sessions)
    assert_sessions_equal(read_logs([logs, logs / "a.csv"], TASK), sessions)  # a file named twice counts once
    assert_sessions_equal(read_logs(str(logs), table_carrying()), sessions)


def test_labels_as_ints_or_strings_and_extra_columns(tmp_path):
    lines = [
        {"session": "s1", "participant": "p1", "step": 0, "state": 4, "robot_action": "cw", "human_action": "ccw", "note": [1, 2]},
        {"session": "s1", "participant": "p1", "step": 1.0, "state": "4", "robot_action": "cw", "human_action": "cw", "note": None},
        {"session": 7, "participant": 3, "step": "0", "state": 5.0, "robot_action": "ccw", "human_action": "ccw"},
    ]
    path = tmp_path / "logs.jsonl"
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n\n")
    s = read_logs(path, TASK)
    assert s.session_ids.tolist() == ["7", "s1"]
    assert s.participant_ids.tolist() == ["3", "p1"]
    assert s.state.tolist() == [[5, 0], [4, 4]]
    assert s.human_action.tolist() == [[1, 0], [1, 0]]
    assert s.mask.tolist() == [[True, False], [True, True]]
    assert s.participant.tolist() == [0, 1]

    table = pa.table(
        {
            "extra": [1.5, 2.5],
            "session": ["a", "a"],
            "participant": ["p", "p"],
            "step": pa.array([1, 0], pa.int32()),
            "state": pa.array([5, 4], pa.int8()),
            "robot_action": ["cw", "cw"],
            "human_action": ["cw", "cw"],
            "round": pa.array([None, None], pa.int64()),
            "condition": [None, None],
        }
    )
    pq.write_table(table, tmp_path / "logs.parquet")
    s = read_logs(tmp_path / "logs.parquet", TASK)
    assert s.state.tolist() == [[4, 5]] and s.round.tolist() == [-1] and s.condition.tolist() == [""]

    write_csv(tmp_path / "x.csv", "s1,p1,0,4,cw,ccw,hello,3,ctl", header=HEADER + ",comment,round,condition")
    s = read_logs(tmp_path / "x.csv", TASK)
    assert s.round.tolist() == [3] and s.condition.tolist() == ["ctl"]


def test_csv_rows_count_like_a_spreadsheet(tmp_path):
    """Blank lines keep their number, a quoted cell spanning lines is one row, all-empty rows are skipped."""
    path = tmp_path / "logs.csv"
    path.write_text(HEADER + ",note\n" + 's1,p1,0,4,cw,ccw,"two\nlines"\n' + "\n" + ",,,,,,\n" + "s1,p1,1,4,cw,cww,\n")
    assert problems_of(path) == [
        f"{path}:5: column 'human_action': unknown label 'cww' for task table-carrying (expected one of: cw, ccw)"
    ]


def test_public_api():
    assert set(coadapt.logs.__all__) >= {"read_logs", "write_logs", "validate_logs", "LogError", "Sessions", "sessions_from_arrays"}
    assert issubclass(LogError, ValueError)


@pytest.mark.parametrize("module", [coadapt.logs.io, coadapt.logs.validate])
def test_docstring_examples_run(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0


# ---------------------------------------------------------------- errors, one kind at a time


def test_unknown_label_message_is_the_spec_example(tmp_path):
    path = write_csv(tmp_path / "logs.csv", *good_rows(n=15), "s1,p1,15,4,cw,cww")
    assert problems_of(path) == [
        f"{path}:17: column 'human_action': unknown label 'cww' for task table-carrying (expected one of: cw, ccw)"
    ]


def test_unknown_state_and_robot_labels(tmp_path):
    path = write_csv(tmp_path / "logs.csv", "s1,p1,0,11,cw,cw", "s1,p1,1,4,left,cw")
    assert problems_of(path) == [
        f"{path}:2: column 'state': unknown label '11' for task table-carrying (expected one of: 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10)",
        f"{path}:3: column 'robot_action': unknown label 'left' for task table-carrying (expected one of: cw, ccw)",
    ]


@pytest.mark.parametrize("fmt", FORMATS)
def test_missing_column(tmp_path, fmt):
    path = tmp_path / f"logs.{fmt}"
    rows = [{"session": "s1", "participant": "p1", "step": 0, "state": "4", "human_action": "cw"}]
    if fmt == "csv":
        write_csv(path, "s1,p1,0,4,cw", header="session,participant,step,state,human_action")
        where = f"{path}:1"
    elif fmt == "jsonl":
        path.write_text(json.dumps(rows[0]) + "\n")
        where = f"{path}"
    else:
        pq.write_table(pa.Table.from_pylist(rows), path)
        where = f"{path}"
    assert problems_of(path) == [
        f"{where}: missing column 'robot_action' (columns: 'session', 'participant', 'step', 'state', 'human_action')"
    ]


def test_empty_files(tmp_path):
    (tmp_path / "a.csv").write_text("")
    write_csv(tmp_path / "b.csv")
    (tmp_path / "c.jsonl").write_text("\n  \n")
    pq.write_table(pa.table({c: pa.array([], pa.string()) for c in HEADER.split(",")}), tmp_path / "d.parquet")
    assert problems_of(tmp_path) == [
        f"{tmp_path / 'a.csv'}: empty file",
        f"{tmp_path / 'b.csv'}: empty file (a header but no data rows)",
        f"{tmp_path / 'c.jsonl'}: empty file",
        f"{tmp_path / 'd.parquet'}: empty file (no rows)",
    ]


def test_missing_values_csv(tmp_path):
    path = write_csv(tmp_path / "logs.csv", "s1,p1,0,,cw,ccw", "s1,p1,1,4,NaN,ccw", "s1,,2,4,cw,ccw", "s1,p1,3,4,cw")
    assert problems_of(path) == [
        f"{path}:2: column 'state': missing value (empty or NaN)",
        f"{path}:3: column 'robot_action': missing value (empty or NaN)",
        f"{path}:4: column 'participant': missing value (empty or NaN)",
        f"{path}:5: column 'human_action': missing value (empty or NaN)",
    ]


def test_missing_values_jsonl_and_parquet(tmp_path):
    base = {"session": "s1", "participant": "p1", "step": 0, "state": 4, "robot_action": "cw", "human_action": "cw"}
    lines = [dict(base, state=None), dict(base, step=1, human_action=float("nan")), {k: v for k, v in base.items() if k != "robot_action"} | {"step": 2}]
    path = tmp_path / "logs.jsonl"
    path.write_text("\n".join(json.dumps(x) for x in lines))  # json writes NaN for nan
    assert problems_of(path) == [
        f"{path}:1: column 'state': missing value (empty or NaN)",
        f"{path}:2: column 'human_action': missing value (empty or NaN)",
        f"{path}:3: column 'robot_action': missing value (empty or NaN)",
    ]
    path = tmp_path / "logs.parquet"
    pq.write_table(pa.Table.from_pylist([base, dict(base, step=1, state=None)]), path)
    assert problems_of(path) == [f"{path}:3: column 'state': missing value (empty or NaN)"]


def test_bad_cell_types_jsonl(tmp_path):
    base = {"session": "s1", "participant": "p1", "step": 0, "state": 4, "robot_action": "cw", "human_action": "cw"}
    path = tmp_path / "logs.jsonl"
    path.write_text(json.dumps(dict(base, state=True)) + "\n" + json.dumps(dict(base, step=1, session=["s1"])) + "\n")
    assert problems_of(path) == [
        f"{path}:1: column 'state': expected a string or integer, got a boolean (true)",
        f"{path}:2: column 'session': expected a string or integer, got an array",
    ]


def test_non_integer_step(tmp_path):
    path = write_csv(tmp_path / "logs.csv", "s1,p1,0,4,cw,cw", "s1,p1,1.5,4,cw,cw", "s2,p1,one,4,cw,cw")
    assert problems_of(path) == [
        f"{path}:3: column 'step': step is not a whole number: '1.5'",
        f"{path}:4: column 'step': step is not a whole number: 'one'",
    ]


def test_non_contiguous_and_duplicate_steps(tmp_path):
    path = write_csv(
        tmp_path / "logs.csv",
        "s1,p1,0,4,cw,cw",
        "s1,p1,1,4,cw,cw",
        "s1,p1,4,4,cw,cw",  # row 4: jumps 1 -> 4
        "s2,p1,1,4,cw,cw",  # row 5: starts at 1
        "s2,p1,2,4,cw,cw",
        "s3,p1,0,4,cw,cw",  # row 7
        "s3,p1,1,4,cw,cw",
        "s3,p1,0,4,cw,cw",  # row 9: duplicate of row 7
        "s1,p1,6,4,cw,cw",  # row 10: jumps 4 -> 6
    )
    assert problems_of(path) == [
        f"{path}:4: column 'step': session 's1' jumps from step 1 to 4 (missing 2..3)",
        f"{path}:5: column 'step': session 's2' starts at step 1, not 0",
        f"{path}:9: column 'step': duplicate step 0 in session 's3' (also at row 7)",
        f"{path}:10: column 'step': session 's1' jumps from step 4 to 6 (missing 5)",
    ]


def test_session_split_across_participants(tmp_path):
    path = write_csv(tmp_path / "logs.csv", "s1,p1,0,4,cw,cw", "s1,p2,1,4,cw,cw", "s1,p2,2,4,cw,cw", "s2,p2,0,4,cw,cw")
    assert problems_of(path) == [
        f"{path}:3: column 'participant': session 's1' is split across participants: 'p2' here, 'p1' at row 2"
    ]


def test_session_with_two_rounds_or_conditions(tmp_path):
    path = write_csv(
        tmp_path / "logs.csv", "s1,p1,0,4,cw,cw,a,0", "s1,p1,1,4,cw,cw,b,1", "s2,p1,0,4,cw,cw,a,x", header=HEADER + ",condition,round"
    )
    assert problems_of(path) == [
        f"{path}:3: column 'condition': session 's1' has condition 'b' here but 'a' at row 2",
        f"{path}:3: column 'round': session 's1' has round 1 here but 0 at row 2",
        f"{path}:4: column 'round': not a whole number: 'x'",
    ]


def test_session_in_two_files(tmp_path):
    a = write_csv(tmp_path / "a.csv", *good_rows("s1"), *good_rows("s2"))
    b = tmp_path / "b.jsonl"
    b.write_text(
        "\n".join(
            json.dumps({"session": s, "participant": "p1", "step": 0, "state": 4, "robot_action": "cw", "human_action": "cw"})
            for s in ("s3", "s2")
        )
    )
    assert problems_of([a, b]) == [
        f"{b}:2: column 'session': session 's2' also appears in {a} (row 5); a session must be in one file"
    ]


def test_bad_json_lines(tmp_path):
    good = json.dumps({"session": "s1", "participant": "p1", "step": 0, "state": 4, "robot_action": "cw", "human_action": "cw"})
    path = tmp_path / "logs.jsonl"
    path.write_bytes((good + "\n" + '{"session": "s1", "step": \n' + "\n" + "[1, 2]\n" + '"\xff"\n').encode() + b"\xff\xfe\n")
    assert problems_of(path) == [
        f"{path}:2: invalid JSON (Expecting value at column 27)",
        f"{path}:4: expected a JSON object, got an array",
        f"{path}:5: expected a JSON object, got a string",
        f"{path}:6: not UTF-8 text (byte 0xff)",
    ]


def test_unreadable_files(tmp_path):
    (tmp_path / "a.parquet").write_bytes(b"PAR1 this is not parquet")
    (tmp_path / "b.csv").write_bytes(HEADER.encode() + b"\ns1,p1,0,4,cw,cw\n\xff\n")
    problems = problems_of(tmp_path)
    assert len(problems) == 2
    assert problems[0].startswith(f"{tmp_path / 'a.parquet'}: unreadable parquet file (")
    assert problems[1] == f"{tmp_path / 'b.csv'}:3: not UTF-8 text (byte 0xff)"


def test_bad_paths(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "empty").mkdir()
    assert problems_of([tmp_path / "nope.csv", tmp_path / "notes.txt", tmp_path / "empty"]) == [
        f"{tmp_path / 'nope.csv'}: no such file or directory",
        f"{tmp_path / 'notes.txt'}: unsupported file type '.txt' (expected one of: .csv, .jsonl, .parquet)",
        f"{tmp_path / 'empty'}: directory has no .csv, .jsonl, .parquet files",
    ]
    assert problems_of([]) == ["no log files given"]


def test_ragged_csv_rows(tmp_path):
    path = write_csv(tmp_path / "logs.csv", "s1,p1,0,4,cw,cw,extra", "s1,p1,1,4,cw")
    assert problems_of(path) == [
        f"{path}:2: row has 7 cells but the header has 6",
        f"{path}:3: column 'human_action': missing value (empty or NaN)",
    ]


def test_parquet_rows_are_numbered_as_if_saved_as_csv(tmp_path):
    rows = [{"session": "s1", "participant": "p1", "step": t, "state": "4", "robot_action": "cw", "human_action": "cw"} for t in range(3)]
    rows[2]["human_action"] = "cww"
    path = tmp_path / "logs.parquet"
    pq.write_table(pa.Table.from_pylist(rows), path)
    assert problems_of(path) == [
        f"{path}:4: column 'human_action': unknown label 'cww' for task table-carrying (expected one of: cw, ccw)"
    ]


def test_every_problem_is_listed_in_file_and_row_order(tmp_path):
    a = write_csv(tmp_path / "a.csv", "s1,p1,0,4,cw,cww", "s1,p1,1,99,cw,cw", "s1,p1,3,4,cw,cw")
    b = write_csv(tmp_path / "b.csv", "s2,p1,0,4,up,cw", header="session,participant,step,state,robot_action,human_action,round")
    problems = problems_of([a, b])
    assert [p.split(": ")[0] for p in problems] == [f"{a}:2", f"{a}:3", f"{a}:4", f"{b}:2"]


def test_more_than_twenty_problems_are_truncated(tmp_path):
    path = write_csv(tmp_path / "logs.csv", *[f"s1,p1,{t},4,cw,bad{t}" for t in range(25)])
    with pytest.raises(LogError) as info:
        read_logs(path, TASK)
    err = info.value
    assert len(err.problems) == 25
    lines = str(err).splitlines()
    assert len(lines) == 21
    assert lines[:20] == err.problems[:20]
    assert lines[0].startswith(f"{path}:2: column 'human_action': unknown label 'bad0'")
    assert lines[-1] == "... and 5 more"
    assert str(LogError(err.problems[:20])).splitlines() == err.problems[:20]


def test_validate_logs_does_not_raise(tmp_path):
    good = write_csv(tmp_path / "good.csv", *good_rows())
    assert validate_logs(good, TASK) == []
    bad = write_csv(tmp_path / "bad.csv", "s1,p1,0,4,cw,cww")
    assert len(validate_logs(bad, TASK)) == 1
    assert validate_logs(tmp_path / "missing.csv", TASK) == [f"{tmp_path / 'missing.csv'}: no such file or directory"]


# ---------------------------------------------------------------- writing


def test_write_is_atomic(tmp_path, rng, monkeypatch):
    path = tmp_path / "logs.csv"
    sessions = make_sessions(rng)
    write_logs(sessions, path)
    before = path.read_bytes()

    def broken(f, columns):
        f.write(b"session,partic")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(coadapt.logs.io, "_write_csv", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_logs(make_sessions(rng, lengths=(1,)), path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["logs.csv"]


def test_write_refuses_what_logs_cannot_hold(tmp_path, rng):
    sessions = make_sessions(rng)
    with pytest.raises(ValueError, match="unsupported file type"):
        write_logs(sessions, tmp_path / "logs.xlsx")
    holes = sessions._replace(mask=sessions.mask.copy())
    holes.mask[2, 1] = False
    with pytest.raises(ValueError, match="prefix"):
        write_logs(holes, tmp_path / "logs.csv")
    with pytest.raises(ValueError, match="has no steps"):
        write_logs(sessions._replace(mask=sessions.mask & (np.arange(4) != 1)[:, None]), tmp_path / "logs.csv")
    with pytest.raises(ValueError, match="missing value"):
        write_logs(sessions._replace(session_ids=np.array(["a", "nan", "b", "c"])), tmp_path / "logs.csv")
    with pytest.raises(ValueError, match="out of range"):
        write_logs(sessions._replace(human_action=sessions.human_action + 5), tmp_path / "logs.csv")
    assert os.listdir(tmp_path) == []
