"""`coadapt study NAME` (SPEC section 9): the table, --json, and exit 2 on bad input."""

import json

from coadapt.cli import main


def test_unknown_study_exits_2(capsys):
    assert main(["study", "no-such-study", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "unknown study 'no-such-study'" in err and "mutual-adaptation" in err and "oscillation" in err


def test_participants_below_one_exits_2(capsys):
    assert main(["study", "oscillation", "--participants", "0", "--quiet"]) == 2
    assert "--participants 0" in capsys.readouterr().err


def test_json_prints_one_object(capsys):
    assert main(["study", "oscillation", "--participants", "40", "--seed", "3", "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["misread"]) == {"1", "3"} and out["paper"] == {"1": 0.23}


def test_table_shows_the_paper_beside_the_study(capsys):
    assert main(["study", "oscillation", "--participants", "40", "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "misread: share by memory k"
    assert "paper" in lines[1] and "study" in lines[1]
    assert lines[2].split()[0] == "1" and lines[2].endswith("0.230")
    assert lines[3].split()[0] == "3" and lines[3].endswith("-")


def test_every_registered_study_has_a_table_row_per_cell():
    from coadapt.studies.registry import STUDIES, table

    assert {"mutual-adaptation", "oscillation", "cross-training"} <= set(STUDIES)
    fake = {"similarity": {"cross-training": {"mean": 0.9, "ci95": [0.8, 1.0]}, "reward-assignment": {"mean": 0.7,
            "ci95": [0.6, 0.8]}}, "entropy_rate": {"cross-training": [1.0]},
            "paper": {"cross-training": 0.96, "reward-assignment": 0.75}}
    rows = table("cross-training", fake).splitlines()[2:]
    assert [r.split()[0] for r in rows] == ["cross-training", "reward-assignment"]
    assert rows[0].split()[1] == "0.900" and rows[0].endswith("0.960")
