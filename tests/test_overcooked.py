"""The Overcooked human-human trials: restricted unpickling, parsing, sessions, logs and the CLI.

The data are read from the installed ``overcooked-ai`` package (``make install`` puts it there);
nothing of them is copied into the repository.
"""

import ast
import importlib.metadata
import io
import os
import pickle

import numpy as np
import pandas as pd
import pytest

from coadapt.cli import main
from coadapt.errors import InputError
from coadapt.logs import read_logs, write_logs
from coadapt.tasks import get_task, task_names
from coadapt.tasks import overcooked as oc


@pytest.fixture(scope="module")
def trials():
    return {split: oc.load_trials(split) for split in oc.SPLITS}


@pytest.fixture(scope="module")
def sessions(trials):
    return {split: oc.overcooked_sessions(split, trials=trials[split]) for split in oc.SPLITS}


# --- the restricted unpickler ---------------------------------------------------------------


class _System:
    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def test_restricted_unpickler_refuses_os_system(tmp_path):
    marker = tmp_path / "ran"
    payload = pickle.dumps(_System(f"touch {marker}"))
    with pytest.raises(InputError, match=r"refusing to unpickle (posix|nt)\.system"):
        oc.RestrictedUnpickler(io.BytesIO(payload)).load()
    assert not marker.exists()
    # a frame pickled by today's pandas needs other classes: refused too, not half-trusted
    with pytest.raises(InputError, match="refusing to unpickle"):
        oc.RestrictedUnpickler(io.BytesIO(pickle.dumps(pd.DataFrame({"a": [1, 2]})))).load()


def test_restricted_unpickler_reads_what_pandas_reads(trials):
    for split in oc.SPLITS:
        reference = pd.read_pickle(oc.data_path(split))  # the trusted file, read by pandas in this test only
        assert reference.equals(trials[split]) and list(reference.columns) == list(trials[split].columns)


def test_allow_list_is_minimal():
    """Every admitted object is needed by a data file: removing any one of them breaks a load."""
    names = list(oc._allowed())
    for name in names:
        class Fewer(oc.RestrictedUnpickler):
            def __init__(self, file):
                super().__init__(file)
                del self._allowed[name]

        failed = False
        for split in oc.SPLITS:
            with open(oc.data_path(split), "rb") as f:
                try:
                    Fewer(f).load()
                except InputError:
                    failed = True
        assert failed, f"{name} is not needed"


def test_missing_package_names_the_install_command(monkeypatch):
    def absent(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", absent)
    monkeypatch.setattr("sys.path", [])
    with pytest.raises(InputError, match=r"pip install --no-deps overcooked-ai==1\.1\.0"):
        oc.data_path("train")
    with pytest.raises(InputError, match="unknown Overcooked split 'dev'"):
        oc.data_path("dev")


def test_package_is_not_imported(trials):
    import sys

    assert "overcooked_ai_py" not in sys.modules and "gym" not in sys.modules


# --- parsing ----------------------------------------------------------------------------------


def test_every_joint_action_form_parses(trials):
    name = {(0, -1): "up", (0, 1): "down", (1, 0): "right", (-1, 0): "left", (0, 0): "stay", "INTERACT": "interact"}
    forms = set(trials["train"]["joint_action"]) | set(trials["test"]["joint_action"])
    assert len(forms) == 36
    pairs = set()
    for text in forms:
        expected = tuple(oc.ACTIONS.index(name[a if isinstance(a, str) else tuple(a)]) for a in ast.literal_eval(text))
        assert oc.parse_joint_action(text) == expected, text
        pairs.add(expected)
    assert pairs == {(a, b) for a in range(6) for b in range(6)}
    for bad in ("[[0, 2], [0, 0]]", "[[0, 0]]", "['JUMP', [0, 0]]", "os.system('x')", "[[0.0, 1.0], [0, 0]]"):
        with pytest.raises(InputError, match="joint action"):
            oc.parse_joint_action(bad)


def test_fast_state_parse_equals_the_literal(trials):
    states = trials["test"]["state"].to_numpy()[::97]
    for text in states:
        assert oc.parse_state(text) == ast.literal_eval(text)
    assert oc.parse_state("{'players': [{'held_object': {'name': \"chef's dish\"}}]}") == {
        "players": [{"held_object": {"name": "chef's dish"}}]}  # a quote inside: the literal path


def test_coarse_state_of_hand_made_states():
    pots = [(2, 0), (4, 1)]
    state = {"players": [{"held_object": {"name": "soup"}}, {"held_object": {"name": "dish"}}],
             "objects": {"a": {"name": "soup", "position": [4, 1], "state": ["onion", 3, 25]},
                         "b": {"name": "soup", "position": [0, 0], "state": ["onion", 3, 25]},  # on a counter
                         "c": {"name": "onion", "position": [2, 0]}}}
    held, pot = oc.coarse_state(state, pots)
    assert [oc.HELD[h] for h in held] == ["soup", "dish"] and oc.pot_labels(2)[pot] == "ER"
    labels = oc.state_labels(2)
    assert labels[oc.state_index(held[0], held[1], pot)] == "soup/dish/ER"
    assert labels[oc.state_index(held[1], held[0], pot)] == "dish/soup/ER"
    with pytest.raises(InputError, match="holds 'knife'"):
        oc.coarse_state({"players": [{"held_object": {"name": "knife"}}, {}], "objects": {}}, pots)
    with pytest.raises(InputError, match="1 players"):
        oc.coarse_state({"players": [{}], "objects": {}}, pots)


# --- tasks ------------------------------------------------------------------------------------


def test_tasks_are_registered_and_refused_by_planning(tmp_path, capsys):
    for layout in oc.LAYOUTS:
        task = get_task(f"overcooked-{layout}")
        assert f"overcooked-{layout}" in task_names() and task.name == f"overcooked-{layout}"
        assert task.num_states == 5 * 5 * len(oc.pot_labels(oc.NUM_POTS[layout]))
        assert task.modes == () and task.preferred_mode == -1 and task.valid is None
        assert task.human_mode_action.shape == task.robot_mode_action.shape == (0, task.num_states)
        assert np.array_equal(task.next_state, np.broadcast_to(np.arange(task.num_states)[:, None, None],
                                                               task.next_state.shape))
        assert not task.reward.any() and not task.terminal.any()
    out = tmp_path / "x.pomdp"
    assert main(["export", "--task", "overcooked-random0", "--format", "pomdp", "--out", str(out)]) == 2
    assert "has no modes" in capsys.readouterr().err and not out.exists()


# --- sessions ---------------------------------------------------------------------------------


def test_counts_match_the_data(trials, sessions):
    expected = {"train": (39, 16), "test": (37, 17)}
    for split in oc.SPLITS:
        df = trials[split]
        assert set(df["layout_name"]) == set(oc.LAYOUTS)
        assert (df.groupby(["layout_name", "workerid_num"]).ngroups, df["workerid_num"].nunique()) == expected[split]
        total_sessions, workers = 0, set()
        for layout, logs in sessions[split].items():
            rows = df[df["layout_name"] == layout]
            sizes = rows.groupby("workerid_num").size()
            assert logs.num_sessions == logs.num_participants == 2 * len(sizes)
            assert sorted(logs.lengths.tolist()) == sorted(np.repeat(sizes.to_numpy(), 2).tolist())
            assert int(logs.lengths.sum()) == 2 * len(rows)
            workers |= {p.split("-")[0] for p in logs.participant_ids}
            total_sessions += logs.num_sessions
        assert total_sessions == 2 * expected[split][0] and len(workers) == expected[split][1]


def test_players_mirror_each_other(sessions):
    logs = sessions["test"]["coordination_ring"]
    labels = np.array(logs.state_labels)
    for s in range(0, logs.num_sessions, 2):
        n = logs.lengths[s]
        assert logs.session_ids[s].endswith("-p0") and logs.session_ids[s + 1] == logs.session_ids[s][:-1] + "1"
        assert np.array_equal(logs.human_action[s, :n], logs.robot_action[s + 1, :n])
        assert np.array_equal(logs.robot_action[s, :n], logs.human_action[s + 1, :n])
        mine = [label.split("/") for label in labels[logs.state[s, :n]]]
        theirs = [label.split("/") for label in labels[logs.state[s + 1, :n]]]
        assert all(a == [b[1], b[0], b[2]] for a, b in zip(mine, theirs))
    assert (logs.state[:, 0] == get_task("overcooked-coordination_ring").start_state).all()


def test_sessions_validate_and_round_trip(sessions, tmp_path):
    for layout in ("cramped_room", "random0"):
        logs, task = sessions["train"][layout], get_task(f"overcooked-{layout}")
        for suffix in (".csv", ".parquet"):
            path = tmp_path / f"{layout}{suffix}"
            write_logs(logs, path)
            back = read_logs(path, task)
            for field, a, b in zip(logs._fields, logs, back):
                assert np.array_equal(np.asarray(a), np.asarray(b)), (layout, suffix, field)


def test_every_pot_status_and_held_item_occurs(sessions):
    """The coarse state is not degenerate: every pot status and (but tomato) every held item shows up."""
    logs = sessions["train"]["asymmetric_advantages"]
    seen = {logs.state_labels[x] for x in np.unique(logs.state[logs.mask])}
    assert {label.split("/")[2] for label in seen} >= {"EE", "EF", "FC", "CR", "ER", "RR"}
    assert {label.split("/")[0] for label in seen} == {"nothing", "onion", "dish", "soup"}


def test_layout_names_and_aliases(trials):
    logs = oc.overcooked_sessions("test", "counter_circuit", trials=trials["test"])
    assert list(logs) == ["random3"]
    with pytest.raises(InputError, match=r"unknown Overcooked layout 'kitchen' \(expected one of: cramped_room"):
        oc.overcooked_sessions("test", "kitchen", trials=trials["test"])


def test_bad_rows_name_the_trial_and_step(trials):
    rows = trials["test"][trials["test"]["layout_name"] == "random0"].copy()
    first = rows.groupby("workerid_num")["cur_gameloop"].idxmin().iloc[0]
    worker = rows.loc[first, "workerid_num"]
    rows.loc[rows.index[(rows["workerid_num"] == worker) & (rows["cur_gameloop"] == 3)], "state"] = "{'players': []}"
    with pytest.raises(InputError, match=rf"trial random0-w{worker:02d}, step 3: state has 0 players"):
        oc.overcooked_sessions("test", "random0", trials=rows)


# --- the command line -------------------------------------------------------------------------


def test_cli_writes_logs(tmp_path):
    out = tmp_path / "cramped.jsonl"
    assert main(["import", "overcooked", "--split", "test", "--layout", "cramped_room", "--out", str(out), "--quiet"]) == 0
    logs = read_logs(out, get_task("overcooked-cramped_room"))
    assert logs.num_sessions == 16 and logs.session_ids[0] == "cramped_room-w02-p0"
    folder = tmp_path / "all"
    assert main(["import", "overcooked", "--split", "train", "--out", str(folder), "--format", "parquet", "--quiet"]) == 0
    assert sorted(os.listdir(folder)) == sorted(f"{layout}.parquet" for layout in oc.LAYOUTS)


@pytest.mark.parametrize("argv, message", [
    (["--layout", "kitchen", "--out", "x.csv"], "unknown Overcooked layout 'kitchen' (expected one of: cramped_room"),
    (["--layout", "random0", "--out", "x.txt"], "logs are written as .csv"),
    (["--out", "x.csv"], "without --layout, --out is a directory"),
    (["--layout", "random0", "--out", "x.csv", "--format", "csv"], "with --layout the --out extension picks"),
])
def test_cli_refuses_bad_options(tmp_path, capsys, argv, message):
    argv = [str(tmp_path / a) if a.startswith("x.") else a for a in argv]
    assert main(["import", "overcooked", "--split", "test", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert os.listdir(tmp_path) == []


# --- the held-out study's pieces --------------------------------------------------------------


def test_one_type_fit_is_hard_em_with_one_type():
    from coadapt.models.types_data import count_tokens
    from coadapt.models.types_em import hard_em
    from coadapt.studies.overcooked import one_type_fit, point_log_likelihood, posterior_predictive

    tokens = [[0, 1, 2, 3, 0, 1], [2, 3, 2, 3, 0, 0], [1, 1, 0, 3, 2, 2]]
    counts = count_tokens(tokens, [[True] * 6, [True] * 6, [True] * 4 + [False] * 2], [0, 1, 2], 3, 4)
    em = hard_em(counts, 1, seed=0, restarts=1, smoothing=0.1)
    w, start, transition = one_type_fit(counts, smoothing=0.1)
    np.testing.assert_allclose(start, em.start, atol=1e-6)
    np.testing.assert_allclose(transition, em.transition, atol=1e-6)
    ll = point_log_likelihood(counts, w, start, transition)
    by_hand = ((np.log(start[0])[None] * counts.start).sum(1)
               + (np.log(transition[0])[None] * counts.transitions).sum((1, 2)))
    np.testing.assert_allclose(ll, by_hand, rtol=1e-5)
    # the predictive of identical draws is their likelihood; of two draws, the log of the mean
    np.testing.assert_allclose(posterior_predictive(np.stack([ll, ll, ll])), ll, rtol=1e-12)
    np.testing.assert_allclose(posterior_predictive(np.log([[0.1], [0.3]])), np.log([0.2]), rtol=1e-12)
