"""`coadapt fit`, `summary`, `compare`, `models`: options from the registry, warnings, exit codes."""

import json

import arviz as az
import numpy as np
import pytest

from coadapt import cli
from coadapt.cli import main


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("clifit")
    path = d / "logs.csv"
    assert main(["simulate", "--participants", "40", "--sessions", "2", "--out", str(path), "--seed", "3", "--quiet"]) == 0
    return path


def run(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_fit_help_lists_every_registered_model(capsys):
    from coadapt.models import model_names

    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    out = capsys.readouterr().out
    for name in model_names():
        assert name in out


def test_fit_writes_posterior_summary_json_and_hides_participants_with_a_note(logs, tmp_path, capsys):
    out, js = tmp_path / "post.nc", tmp_path / "s.json"
    rc, stdout, err = run(["fit", "bam", str(logs), "--out", str(out), "--summary", str(js), "--chains", "2",
                           "--draws", "200", "--warmup", "200", "--seed", "1"], capsys)
    assert rc == 0
    idata = az.from_netcdf(out)
    assert idata.posterior["alpha"].dims == ("chain", "draw", "participant")
    report = json.loads(js.read_text())
    assert set(report) >= {"parameters", "converged", "divergences", "rhat_max", "ess_bulk_min", "ess_tail_min"}
    row = report["parameters"]["alpha_mean"]
    assert set(row) == {"mean", "sd", "hdi_3%", "hdi_97%", "mcse_mean", "mcse_sd", "ess_bulk", "ess_tail", "r_hat"}
    assert len([k for k in report["parameters"] if k.startswith("alpha[")]) == 40
    assert "10 more participant rows not shown" in stdout and "alpha[all]" not in stdout
    rc, again, _ = run(["summary", str(out), "--all"], capsys)
    assert rc == 0 and "more participant rows" not in again and again.count("alpha[") == 40


def test_warning_on_stderr_even_with_quiet(logs, tmp_path, capsys):
    rc, stdout, err = run(["fit", "bam", str(logs), "--out", str(tmp_path / "p.nc"), "--chains", "2", "--draws", "20",
                           "--warmup", "20", "--quiet"], capsys)
    assert rc == 0
    assert "coadapt: warning:" in err and "did not converge" in err and "ess_bulk < 400" in err
    assert stdout == ""


def test_bad_options_are_refused_before_any_work(logs, tmp_path, capsys):
    out = tmp_path / "p.nc"
    cases = [
        (["--alpha-grid", "0,1.5", "--alpha-prior", "grid"], "alpha_grid"),
        (["--k", "0"], "k=0"),
        (["--eps", "1.5"], "must lie in [0, 1]"),
        (["--method", "svi", "--chains", "2"], "chains: MCMC-only"),
        (["--method", "svi", "--warmup", "10"], "warmup: MCMC-only"),
        (["--svi-steps", "10"], "svi-steps: SVI-only"),
        (["--draws", "0"], "draws=0"),
        (["--summary", "x.txt"], "--summary"),
    ]
    for extra, message in cases:
        rc, _, err = run(["fit", "bam", str(logs), "--out", str(out), "--quiet"] + extra, capsys)
        assert rc == 2, extra
        assert message in err, (extra, err)
        assert len(err.strip().splitlines()) == 1
        assert not out.exists()


def test_svi_reports_the_elbo_and_takes_its_own_options(logs, tmp_path, capsys):
    out = tmp_path / "svi.nc"
    rc, stdout, err = run(["fit", "bam", str(logs), "--out", str(out), "--method", "svi", "--draws", "1000",
                           "--svi-steps", "2000"], capsys)
    assert rc == 0
    idata = az.from_netcdf(out)
    assert idata.posterior["alpha"].shape == (1, 1000, 40)
    assert idata["svi"].sizes["svi_step"] == 2000
    assert "ELBO" in stdout and "divergences" not in stdout and "r_hat" not in stdout


def test_eps_zero_impossible_action_is_an_input_error(tmp_path, capsys):
    path = tmp_path / "noisy.csv"
    assert main(["simulate", "--participants", "3", "--sessions", "2", "--eps", "0.5", "--out", str(path), "--quiet"]) == 0
    rc, _, err = run(["fit", "bam", str(path), "--out", str(tmp_path / "p.nc"), "--eps", "0", "--alpha-prior", "grid",
                      "--alpha-grid", "0", "--quiet"], capsys)
    assert rc == 2 and "probability zero for every alpha at session" in err


def test_compare_runs_loo_over_k(logs, capsys):
    rc, stdout, err = run(["compare", str(logs), "--k", "1,3", "--draws", "300", "--quiet", "--json"], capsys)
    assert rc == 0
    table = json.loads(stdout)
    assert set(table) == {"k=1", "k=3", "null"}
    assert all("elpd_loo" in row for row in table.values())


def test_version_interrupt_and_internal_errors(monkeypatch, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and "coadapt" in capsys.readouterr().out

    def interrupted(args):
        raise KeyboardInterrupt

    def broken(args):
        raise ValueError("an internal bug, not bad input")

    parser = cli.build_parser  # the parser binds func at build time: patch through set_defaults

    def patched(func):
        def build():
            p = parser()
            p._subparsers._group_actions[0].choices["models"].set_defaults(func=func)
            return p
        return build

    monkeypatch.setattr(cli, "build_parser", patched(interrupted))
    assert main(["models"]) == 130
    monkeypatch.setattr(cli, "build_parser", patched(broken))
    assert main(["models"]) == 1
    err = capsys.readouterr().err
    assert "internal error: ValueError" in err and "Traceback" not in err
    assert main(["models", "--debug"]) == 1
    assert "Traceback" in capsys.readouterr().err
