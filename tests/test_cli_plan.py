"""`coadapt solve`, `export` and `plan` (SPEC section 5): reports, a fit's settings, bad input, files."""

import json
import math
import os
import stat
from pathlib import Path

import arviz as az
import numpy as np
import pytest

from coadapt._atomic import atomic_path, current_umask
from coadapt.cli import build_parser, main
from coadapt.cli import plan as plan_cli
from coadapt.planning import prior_from_posterior

TIGER = Path(__file__).parent / "data" / "tiger.pomdp"
TIGER_OPTIMUM = 19.3713684  # test_planning.tiger_exact_value(): the belief MDP on listen counts, solved exactly
GRID = (0.0, 0.25, 0.5, 0.75, 1.0)


def write_posterior(path, *, model="bam", k=1, alpha_prior="hierarchical", eps_fixed=math.nan, eps_draws=None,
                    alpha=None, alpha_grid=GRID, drop=()):
    """A posterior file in the layout of `coadapt fit bam`, built directly (2 chains x 50 draws x 3 people)."""
    rng = np.random.default_rng(0)
    post = {"alpha": rng.uniform(size=(2, 50, 3)) if alpha is None else alpha}
    if eps_draws is not None:
        post["eps"] = eps_draws
    if alpha_prior == "hierarchical":
        post["alpha_mean"] = rng.uniform(0.3, 0.7, size=(2, 50))
        post["alpha_concentration"] = rng.uniform(2, 6, size=(2, 50))
    post = {name: v for name, v in post.items() if name not in drop}
    dims = {"alpha": ["participant"]} if "alpha" in post else {}
    idata = az.from_dict(posterior=post, coords={"participant": ["p1", "p2", "p3"]}, dims=dims)
    attrs = {"model": model, "k": k, "alpha_prior": alpha_prior, "eps_fixed": eps_fixed,
             "alpha_grid": np.asarray(alpha_grid, np.float64)}
    idata.posterior.attrs.update({name: v for name, v in attrs.items() if name not in drop})
    idata.to_netcdf(str(path))
    return path


@pytest.fixture
def built(monkeypatch):
    """The keyword arguments of every `bam_momdp` the CLI builds."""
    import coadapt.planning as planning

    calls, real = [], planning.bam_momdp

    def record(task, **kwargs):
        calls.append(kwargs)
        return real(task, **kwargs)

    monkeypatch.setattr(planning, "bam_momdp", record)
    return calls


def one_line_error(capsys) -> str:
    """The single ``coadapt: ...`` line a usage error prints (no traceback)."""
    err = capsys.readouterr().err.strip()
    assert err.startswith("coadapt: ") and "\n" not in err and "Traceback" not in err, err
    return err


# --- reports ---------------------------------------------------------------------------------


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_solve_tiger_json(capsys):
    # 4096 episodes: well inside the evaluation's time limit on a loaded machine (16,384 took 22 s at load 4)
    assert main(["solve", str(TIGER), "--json", "--quiet", "--episodes", "4096"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) >= {"value_initial_belief", "upper_bound", "policy_value", "grid_points", "sweeps", "residual", "seconds"}
    assert report["value_initial_belief"] == pytest.approx(TIGER_OPTIMUM, abs=1e-4)
    assert report["lower_bound"] <= TIGER_OPTIMUM + 1e-6 <= report["upper_bound"] + 2e-6
    pv = report["policy_value"]
    assert pv["exact"] is False and pv["episodes"] == 4096
    assert pv["ci95"][0] <= TIGER_OPTIMUM <= pv["ci95"][1]


def test_export_then_solve_matches_plan(tmp_path, capsys):
    out = tmp_path / "bam.pomdpx"
    assert main(["export", "--task", "table-carrying", "--format", "pomdpx", "--out", str(out), "--quiet"]) == 0
    assert main(["solve", str(out), "--json", "--quiet"]) == 0
    solved = json.loads(capsys.readouterr().out)
    assert main(["plan", "--task", "table-carrying", "--json", "--quiet", "--out", str(tmp_path / "policy.npz")]) == 0
    planned = json.loads(capsys.readouterr().out)
    assert abs(solved["value_initial_belief"] - planned["value_initial_belief"]) < 1e-4
    pv = planned["policy_value"]
    assert pv["exact"] is True and pv["ci95"] == [pv["mean"], pv["mean"]]
    assert planned["lower_bound"] - 1e-4 <= pv["mean"] <= planned["upper_bound"] + 1e-4
    assert (planned["upper_bound"] - pv["mean"]) / pv["mean"] < 1e-3
    with np.load(tmp_path / "policy.npz", allow_pickle=False) as policy:
        assert "q" in policy.files


def test_plan_text_says_exact_and_names_the_bounds(capsys):
    assert main(["plan", "--k", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "95%" not in out
    assert "the returned policy achieves" in out and "(exact)" in out
    assert "(the solver's value; certified bounds:" in out and "<= V* <=" in out


def test_simulated_policy_value_reads_as_an_interval():
    report = {"value_initial_belief": 1.0, "upper_bound": 1.0, "method": "grid", "states": 1, "grid_points": 3,
              "sweeps": 2, "residual": 0.0, "seconds": 0.1,
              "policy_value": {"mean": 0.9, "ci95": [0.8, 1.0], "exact": False, "episodes": 64}}
    lines = plan_cli._report_lines(report)
    assert lines[0] == "value at the initial belief 1.000000 (the solver's value; certified upper bound: V* <= 1.000000)"
    assert lines[1] == "the returned policy achieves 0.900000 (95% interval [0.800000, 1.000000] from 64 simulated episodes)"


def test_every_option_has_help_and_export_has_no_seed():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("solve", "export", "plan"):
        for action in sub.choices[name]._actions:
            assert action.help, f"{name} {action.option_strings or action.dest}: no help"
    options = {a.dest: a for a in sub.choices["export"]._actions}
    assert "seed" not in options and options["format"].choices == ["pomdp", "pomdpx"]
    with pytest.raises(SystemExit) as e:
        main(["export", "--seed", "1", "--format", "pomdp", "--out", "x.pomdp"])
    assert e.value.code == 2


# --- a fitted posterior ------------------------------------------------------------------------


def test_plan_takes_k_and_fixed_eps_from_the_posterior(tmp_path, capsys, built):
    post = write_posterior(tmp_path / "post.nc", k=1, eps_fixed=0.2)
    assert main(["plan", "--posterior", str(post), "--json", "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out)
    (call,) = built
    assert call["k"] == 1 and call["eps"] == 0.2 and tuple(call["alpha_grid"]) == GRID
    np.testing.assert_allclose(call["prior"], prior_from_posterior(az.from_netcdf(post), GRID))
    assert report["policy_value"]["exact"] is True
    assert report["lower_bound"] - 1e-4 <= report["policy_value"]["mean"] <= report["upper_bound"] + 1e-4
    # flags that agree with the fit are accepted
    assert main(["plan", "--posterior", str(post), "--k", "1", "--eps", "0.2", "--json", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["value_initial_belief"] == report["value_initial_belief"]


def test_plan_uses_the_posterior_mean_of_an_inferred_eps(tmp_path, capsys, built):
    eps = np.random.default_rng(1).uniform(0.15, 0.25, size=(2, 50))
    post = write_posterior(tmp_path / "post.nc", eps_draws=eps, alpha_grid=(0.0, 0.5, 1.0))
    assert main(["plan", "--posterior", str(post), "--alpha-grid", "0,0.5,1", "--quiet"]) == 0
    (call,) = built
    assert call["eps"] == pytest.approx(float(eps.mean())) and tuple(call["alpha_grid"]) == (0.0, 0.5, 1.0)


def test_plan_on_a_grid_prior_fit_uses_its_grid(tmp_path, capsys, built):
    grid = (0.0, 0.5, 1.0)
    alpha = np.random.default_rng(2).choice(grid, size=(2, 50, 3))
    post = write_posterior(tmp_path / "post.nc", alpha_prior="grid", alpha_grid=grid, eps_fixed=0.1, alpha=alpha)
    assert main(["plan", "--posterior", str(post), "--quiet"]) == 0
    (call,) = built
    assert tuple(call["alpha_grid"]) == grid and call["eps"] == 0.1
    want = [np.mean(alpha == g) for g in grid]
    np.testing.assert_allclose(call["prior"], want)


@pytest.mark.parametrize("fit, flags, says", [
    ({"eps_fixed": 0.2}, ["--eps", "0.05"], "--eps 0.05 contradicts {post}, which was fitted with eps = 0.2"),
    ({"eps_draws": np.full((2, 50), 0.2)}, ["--eps", "0.2"], "--eps 0.2 contradicts {post}, which inferred eps (posterior mean 0.2)"),
    ({"eps_fixed": 0.2, "k": 2}, ["--k", "3"], "--k 3 contradicts {post}, which was fitted with k = 2"),
    ({"eps_fixed": 0.2, "alpha_prior": "grid", "alpha_grid": (0.0, 0.5, 1.0)}, ["--alpha-grid", "0,0.25,0.5,0.75,1"],
     "--alpha-grid '0,0.25,0.5,0.75,1' contradicts {post}, a grid-prior fit on the alpha grid 0,0.5,1"),
])
def test_flags_that_contradict_the_fit_are_refused(tmp_path, capsys, fit, flags, says):
    post = write_posterior(tmp_path / "post.nc", **fit)
    out = tmp_path / "policy.npz"
    assert main(["plan", "--posterior", str(post), "--out", str(out), "--quiet", *flags]) == 2
    err = one_line_error(capsys)
    assert says.format(post=post) in err and f"drop {flags[0]}" in err
    assert not out.exists()


@pytest.mark.parametrize("fit, says", [
    ({"model": "bam-null"}, "a fit of model 'bam-null'"),
    ({"drop": ("model",)}, "no 'model' attribute"),
    ({"drop": ("alpha",), "eps_fixed": 0.2}, "no posterior 'alpha'"),
    ({"drop": ("k",), "eps_fixed": 0.2}, "no 'k' attribute"),
    ({"k": 0, "eps_fixed": 0.2}, "attribute k = 0"),
    ({"eps_fixed": 1.5}, "eps_fixed = 1.5"),
    ({}, "eps was neither fixed"),
    ({"eps_fixed": 0.2, "alpha_prior": "beta"}, "unknown alpha_prior 'beta'"),
    ({"eps_fixed": 0.2, "alpha_prior": "uniform", "alpha": np.full((2, 50, 3), 1.5)}, "alpha draws must be finite and in [0, 1]"),
])
def test_posteriors_plan_cannot_use_are_refused(tmp_path, capsys, fit, says):
    post = write_posterior(tmp_path / "post.nc", **fit)
    assert main(["plan", "--posterior", str(post), "--quiet"]) == 2
    assert says in one_line_error(capsys)


def test_unreadable_posterior_exit_2(tmp_path, capsys):
    assert main(["plan", "--posterior", str(tmp_path / "missing.nc"), "--quiet"]) == 2
    assert "missing.nc: cannot read it (No such file or directory)" in one_line_error(capsys)
    text = tmp_path / "text.nc"
    text.write_text("not netCDF\n")
    assert main(["plan", "--posterior", str(text), "--quiet"]) == 2
    assert "cannot read it as netCDF" in one_line_error(capsys)


# --- bad options: refused up front, nothing written ------------------------------------------


@pytest.mark.parametrize("flags, says", [
    (["--alpha-grid", "0,1.5"], "--alpha-grid '0,1.5'"),
    (["--alpha-grid", "0.5,0.25"], "--alpha-grid '0.5,0.25'"),
    (["--alpha-grid", "0,x"], "--alpha-grid"),
    (["--k", "0"], "--k 0"),
    (["--eps", "1.5"], "--eps 1.5"),
    (["--eps", "-0.1"], "--eps -0.1"),
    (["--eps", "nan"], "--eps nan"),
    (["--grid-resolution", "0"], "--grid-resolution 0"),
    (["--episodes", "0"], "--episodes 0"),
    (["--task", "nope"], "--task 'nope': unknown task (known: table-carrying"),
])
def test_bad_plan_options_exit_2_and_write_nothing(tmp_path, capsys, flags, says):
    assert main(["plan", "--out", str(tmp_path / "policy.npz"), "--quiet", *flags]) == 2
    assert says in one_line_error(capsys)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("flags, says", [
    (["--k", "0"], "--k 0"),
    (["--eps", "2"], "--eps 2"),
    (["--alpha-grid", "0,1.5"], "--alpha-grid"),
    (["--format", "pomdpx", "--out", "m.pomdp"], "a --format pomdpx model is written as .pomdpx"),
    (["--format", "pomdp", "--out", "m.xml"], "a --format pomdp model is written as .pomdp"),
])
def test_bad_export_options_exit_2_before_any_work(tmp_path, capsys, monkeypatch, built, flags, says):
    args = ["--format", "pomdp", "--out", "m.pomdp"] if "--format" not in flags else []
    monkeypatch.chdir(tmp_path)
    assert main(["export", "--quiet", *args, *flags]) == 2
    assert says in one_line_error(capsys)
    assert built == [] and os.listdir(tmp_path) == []


def test_plan_out_needs_npz(tmp_path, capsys):
    assert main(["plan", "--out", str(tmp_path / "policy.txt"), "--quiet"]) == 2
    assert "the policy is written as .npz" in one_line_error(capsys)


def test_solve_checks_its_options_before_reading(capsys):
    assert main(["solve", str(TIGER), "--episodes", "0", "--quiet"]) == 2
    assert "--episodes 0" in one_line_error(capsys)


def test_bad_model_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.pomdp"
    bad.write_text("discount: 0.95\nvalues: reward\nstates: a b\nactions: x\nobservations: o\nT: x : a : c 1.0\n")
    assert main(["solve", str(bad), "--quiet"]) == 2
    assert "bad.pomdp:6" in one_line_error(capsys)
    assert main(["solve", str(tmp_path / "missing.pomdp"), "--quiet"]) == 2
    assert "missing.pomdp: cannot read it (No such file or directory)" in one_line_error(capsys)


# --- writing: one-line errors, nothing half-written, the umask's permissions ---------------------


def test_out_in_a_place_that_cannot_hold_it_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["export", "--format", "pomdp", "--out", str(blocker / "m.pomdp"), "--quiet"]) == 2
    assert "cannot write in" in one_line_error(capsys)
    assert main(["plan", "--out", str(tmp_path), "--quiet"]) == 2  # a directory, and no .npz
    one_line_error(capsys)
    assert sorted(os.listdir(tmp_path)) == ["file"]


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="needs a user that permissions stop")
def test_out_in_an_unwritable_directory_exit_2(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    assert main(["export", "--format", "pomdp", "--out", str(locked / "m.pomdp"), "--quiet"]) == 2
    assert "cannot write in" in one_line_error(capsys)


@pytest.mark.parametrize("command", [["export", "--format", "pomdp"], ["plan"]])
def test_write_errors_exit_2_in_one_line(tmp_path, capsys, monkeypatch, command):
    """An OSError while writing (the up-front check passed) is a usage error, not a traceback."""
    monkeypatch.setattr(plan_cli, "_check_out", lambda *a: None)
    blocker = tmp_path / "file"
    blocker.write_text("")
    name = "m.pomdp" if command[0] == "export" else "policy.npz"
    assert main([*command, "--k", "1", "--out", str(blocker / name), "--quiet"]) == 2
    assert f"--out {blocker / name}: cannot write it (" in one_line_error(capsys)
    assert sorted(os.listdir(tmp_path)) == ["file"]
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_get_the_umask_permissions(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        assert current_umask() == umask
        with atomic_path(tmp_path / "out.txt") as tmp:
            Path(tmp).write_text("done")
        assert main(["export", "--k", "1", "--format", "pomdp", "--out", str(tmp_path / "m.pomdp"), "--quiet"]) == 0
    finally:
        os.umask(old)
    for name in ("out.txt", "m.pomdp"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode, name


def test_umask_without_proc(monkeypatch):
    import coadapt._atomic as atomic

    def no_proc(*args, **kwargs):
        raise OSError("no /proc here")

    old = os.umask(0o027)
    try:
        monkeypatch.setattr(atomic, "open", no_proc, raising=False)
        assert atomic.current_umask() == 0o027
        assert os.umask(0o027) == 0o027  # and it was left as it was
    finally:
        os.umask(old)


def test_a_failed_write_leaves_nothing(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        Path(tmp).write_text("half")
        raise RuntimeError("interrupted")
    assert os.listdir(tmp_path) == []
