"""The command line: exit codes, outputs, and nothing written on bad input (SPEC section 5)."""

import json
import os

import arviz as az
import numpy as np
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


def test_solve_tiger_json(capsys):
    assert main(["solve", "tests/data/tiger.pomdp", "--json", "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) >= {"value_initial_belief", "upper_bound", "policy_value", "grid_points", "sweeps", "residual", "seconds"}
    assert abs(report["value_initial_belief"] - 19.37) < 0.1
    assert report["upper_bound"] >= report["value_initial_belief"] - 1e-6
    lo, hi = report["policy_value"]["ci95"]
    assert lo <= 19.37 <= hi


def test_export_then_solve_matches_plan(tmp_path, capsys):
    out = tmp_path / "bam.pomdpx"
    assert main(["export", "--task", "table-carrying", "--format", "pomdpx", "--out", str(out), "--quiet"]) == 0
    assert main(["solve", str(out), "--json", "--quiet"]) == 0
    solved = json.loads(capsys.readouterr().out)
    assert main(["plan", "--task", "table-carrying", "--json", "--quiet", "--out", str(tmp_path / "policy.npz")]) == 0
    planned = json.loads(capsys.readouterr().out)
    assert abs(solved["value_initial_belief"] - planned["value_initial_belief"]) < 1e-4
    assert (planned["upper_bound"] - planned["policy_value"]["mean"]) / planned["policy_value"]["mean"] < 1e-3
    with np.load(tmp_path / "policy.npz", allow_pickle=False) as policy:
        assert "q" in policy.files


def test_plan_with_posterior(logs_csv, tmp_path, capsys):
    path, _ = logs_csv
    post = tmp_path / "post.nc"
    assert main(["fit", "bam", str(path), "--out", str(post), "--method", "svi", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["plan", "--posterior", str(post), "--json", "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["upper_bound"] >= report["policy_value"]["mean"] - 1e-4


def test_bad_model_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.pomdp"
    bad.write_text("discount: 0.95\nvalues: reward\nstates: a b\nactions: x\nobservations: o\nT: x : a : c 1.0\n")
    assert main(["solve", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bad.pomdp:6" in err
