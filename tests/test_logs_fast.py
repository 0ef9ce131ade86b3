"""The array-speed reader (`coadapt.logs.fast`) against the exact checker, cell for cell.

Valid logs must give identical `Sessions` by both paths; logs with any problem must make
the fast path step aside (``None``) so that the checker explains every problem.
"""

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from coadapt.logs import LogError, read_logs
from coadapt.logs import io as logs_io
from coadapt.logs.fast import fast_read
from coadapt.logs.validate import check
from coadapt.tasks import table_carrying

TASK = table_carrying()


def _rows(seed, sessions=12):
    rng = np.random.default_rng(seed)
    rows = []
    for s in rng.permutation(sessions):
        person, condition, rnd = f"p{rng.integers(4)}", rng.choice(["", "fixed", "adaptive"]), int(rng.integers(-1, 3))
        for t in range(int(rng.integers(1, 7))):
            rows.append({"session": f"s{s:02d}", "participant": person, "step": t,
                         "state": str(int(rng.integers(len(TASK.state_labels)))),
                         "robot_action": str(rng.choice(TASK.robot_actions)),
                         "human_action": str(rng.choice(TASK.human_actions)), "condition": condition, "round": rnd})
    order = rng.permutation(len(rows))  # rows in any order
    return [rows[i] for i in order]


def _write(path, rows, ints=False):
    columns = list(rows[0])
    if path.endswith(".parquet"):
        data = {c: [r[c] for r in rows] for c in columns}
        if ints:
            data["state"] = [int(v) for v in data["state"]]
        pq.write_table(pa.table(data), path)
    elif path.endswith(".jsonl"):
        with open(path, "w") as f:
            for r in rows:
                f.write(json.dumps({**r, "state": int(r["state"])} if ints else r) + "\n")
    else:
        with open(path, "w") as f:
            f.write(",".join(columns) + "\n")
            for r in rows:
                f.write(",".join(str(r[c]) for c in columns) + "\n")


def _slow(paths):
    records, problems = check(paths, TASK)
    assert not problems, problems
    return logs_io._to_sessions(records, logs_io._task_labels(TASK))


def _same(a, b):
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, tuple):
            assert x == y, name
        else:
            assert np.asarray(x).dtype == np.asarray(y).dtype, name
            np.testing.assert_array_equal(x, y, err_msg=name)


@pytest.mark.parametrize("suffix,ints", [(".csv", False), (".jsonl", False), (".jsonl", True), (".parquet", False),
                                         (".parquet", True)])
def test_valid_logs_read_the_same_by_both_paths(tmp_path, suffix, ints):
    for seed in range(3):
        path = str(tmp_path / f"logs{seed}{suffix}")
        _write(path, _rows(seed), ints)
        fast = fast_read(path, TASK)
        assert fast is not None
        _same(fast, _slow(path))


def test_several_files_and_optional_columns_missing_in_one(tmp_path):
    a, b = _rows(1, 6), [r for r in _rows(2, 6)]
    b = [{**r, "session": "t" + r["session"]} for r in b]
    for r in b:
        del r["condition"], r["round"]
    _write(str(tmp_path / "a.csv"), a)
    _write(str(tmp_path / "b.parquet"), b)
    _same(fast_read(str(tmp_path), TASK), _slow(str(tmp_path)))


@pytest.mark.parametrize("corrupt", ["gap", "duplicate", "split", "label", "missing", "start", "two_files", "nan_step"])
def test_any_problem_goes_to_the_checker(tmp_path, corrupt):
    rows = sorted(_rows(3), key=lambda r: (r["session"], r["step"]))
    long = next(i for i, r in enumerate(rows) if r["step"] == 2)
    if corrupt == "gap":
        rows[long]["step"] = 5
    elif corrupt == "duplicate":
        rows[long]["step"] = 1
    elif corrupt == "split":
        rows[long]["participant"] = "someone-else"
    elif corrupt == "label":
        rows[long]["human_action"] = "sideways"
    elif corrupt == "missing":
        rows[long]["state"] = ""
    elif corrupt == "start":
        rows = [{**r, "step": r["step"] + 1} if r["session"] == rows[0]["session"] else r for r in rows]
    elif corrupt == "nan_step":
        rows[long]["step"] = float("nan")
    path = str(tmp_path / ("logs.parquet" if corrupt == "nan_step" else "logs.csv"))
    _write(path, rows)
    paths = path
    if corrupt == "two_files":
        other = str(tmp_path / "other.csv")
        _write(other, [r for r in rows if r["session"] == rows[0]["session"]])
        paths = [path, other]
    assert fast_read(paths, TASK) is None
    with pytest.raises(LogError) as err:
        read_logs(paths, TASK)
    assert err.value.problems == check(paths, TASK)[1]


def test_joint_action_invalid_in_its_state_goes_to_the_checker(tmp_path):
    from coadapt.tasks.drill import place_and_drill

    task = place_and_drill()
    valid = np.asarray(task.valid)
    x, r, h = map(int, np.argwhere(~valid)[0])
    path = str(tmp_path / "logs.csv")
    with open(path, "w") as f:
        f.write("session,participant,step,state,robot_action,human_action\n")
        f.write(f"s1,p1,0,{task.state_labels[x]},{task.robot_actions[r]},{task.human_actions[h]}\n")
    assert fast_read(path, task) is None
    assert os.path.exists(path) and check(path, task)[1]
