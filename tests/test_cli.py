"""The command line: exit codes, outputs, and nothing written on bad input (SPEC section 5)."""

import json
import os

import arviz as az
import pytest

from coadapt.cli import main


@pytest.fixture(scope="module")
def logs_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    path = d / "logs.csv"
    truth = d / "truth.json"
    rc = main(["simulate", "--participants", "6", "--sessions", "2", "--out", str(path), "--truth", str(truth),
               "--seed", "3", "--quiet"])
    assert rc == 0
    return path, truth


def test_simulate_writes_logs_and_truth(logs_csv):
    path, truth = logs_csv
    header = path.read_text().splitlines()[0].split(",")
    for column in ("session", "participant", "step", "state", "robot_action", "human_action"):
        assert column in header
    alpha = json.loads(truth.read_text())["alpha"]
    assert len(alpha) == 6 and all(0 <= a <= 1 for a in alpha.values())


def test_fit_bam_writes_posterior(logs_csv, tmp_path, capsys):
    path, truth = logs_csv
    out = tmp_path / "post.nc"
    rc = main(["fit", "bam", str(path), "--out", str(out), "--chains", "2", "--draws", "200", "--warmup", "200",
               "--quiet", "--seed", "1"])
    assert rc == 0
    idata = az.from_netcdf(out)
    ids = sorted(json.loads(truth.read_text())["alpha"])
    assert list(idata.posterior["alpha"].coords["participant"].values) == ids
    assert idata.posterior["alpha"].dims == ("chain", "draw", "participant")
    for name in ("eps", "alpha_mean", "alpha_concentration"):
        assert name in idata.posterior
    assert "log_likelihood" in idata.groups()


def test_bad_logs_exit_2_and_write_nothing(logs_csv, tmp_path, capsys):
    path, _ = logs_csv
    lines = path.read_text().splitlines()
    cols = lines[0].split(",")
    row = lines[5].split(",")
    row[cols.index("human_action")] = "cww"
    lines[5] = ",".join(row)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "post.nc"
    rc = main(["fit", "bam", str(bad), "--out", str(out), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "bad.csv:6: column 'human_action': unknown label 'cww' for task table-carrying (expected one of: cw, ccw)" in err
    assert not out.exists()
    assert [p for p in os.listdir(tmp_path) if p != "bad.csv"] == []


def test_usage_errors_exit_2(tmp_path, capsys):
    assert main(["simulate", "--participants", "3", "--out", str(tmp_path / "x.csv"), "--alpha-dist", "beta:1"]) == 2
    assert "alpha-dist" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
    with pytest.raises(SystemExit) as e:
        main(["fit", "bam"])
    assert e.value.code == 2


def test_simulate_options_are_checked_before_any_work(tmp_path, capsys):
    cases = [
        (["--out", str(tmp_path / "x.txt")], "--out"),
        (["--k", "0"], "--k 0"),
        (["--participants", "0"], "--participants 0"),
        (["--eps", "2"], "--eps 2"),
        (["--truth", str(tmp_path / "t.txt")], "--truth"),
        (["--task", "overcooked-cramped_room"], "--task overcooked-cramped_room"),
        (["--task", "place-and-drill", "--types", "efficient,lazy"], "--types"),
        (["--task", "place-and-drill", "--deviation", "1.5"], "--deviation 1.5"),
    ]
    for extra, message in cases:
        argv = ["simulate", "--participants", "3", "--out", str(tmp_path / "x.csv"), "--quiet"] + extra
        assert main(argv) == 2, extra
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, (extra, err)
    assert list(tmp_path.iterdir()) == []
