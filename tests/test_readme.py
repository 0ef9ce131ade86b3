"""The README, run top to bottom: its Python blocks as one script, its command lines through `coadapt`."""

import json
import pathlib
import re
import shlex

import pytest

from coadapt.cli import main

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def blocks(kind: str):
    """The fenced blocks whose info string is ``kind`` ("" for plain fences), in order."""
    out, current, info = [], None, None
    for line in README.read_text().splitlines():
        if line.startswith("```"):
            if current is None:
                current, info = [], line[3:].strip()
            else:
                if info == kind:
                    out.append("\n".join(current) + "\n")
                current = None
        elif current is not None:
            current.append(line)
    return out


def test_readme_python_blocks_run_and_recover_alpha(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    for code in blocks("python"):
        exec(compile(code, str(README), "exec"), scope)
    out = capsys.readouterr().out
    assert "r_hat" in out and "ess_tail" in out and "hdi_3%" in out
    error = float(re.search(r"mean absolute error of alpha: ([0-9.]+)", out).group(1))
    assert error < 0.2
    assert "elpd_loo" in out or "Computed from" in out


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
@pytest.mark.parametrize("skip", [("demo",)])
def test_readme_command_lines_run_in_order(tmp_path, monkeypatch, capsys, skip):
    monkeypatch.chdir(tmp_path)
    commands = [line.split("#")[0].strip() for block in blocks("") for line in block.splitlines()]
    commands = [c for c in commands if c.startswith("coadapt ")]
    assert len(commands) >= 10
    outputs = {}
    for command in commands:
        argv = shlex.split(command)[1:]
        if argv[0] in skip:  # the main job runs as `make demo`
            continue
        rc = main(argv + ["--quiet"] if argv[0] not in ("models",) else argv)
        assert rc == 0, command
        outputs[command] = capsys.readouterr().out
    for name in ("logs.csv", "truth.json", "post.nc", "post.json", "post-svi.nc", "table.pomdpx", "types.nc"):
        assert (tmp_path / name).exists(), name
    assert json.loads((tmp_path / "post.json").read_text())["converged"] is True
    plan = json.loads(next(v for c, v in outputs.items() if c.startswith("coadapt plan")))
    assert plan["lower_bound"] <= plan["policy_value"]["mean"] + 1e-6 <= plan["upper_bound"] + 2e-6
    compare = next(v for c, v in outputs.items() if c.startswith("coadapt compare"))
    assert "k=3" in compare and "null" in compare
    assert "bam" in next(v for c, v in outputs.items() if c.startswith("coadapt models"))
    types = json.loads((tmp_path / "types.json").read_text())
    truth = json.loads((tmp_path / "types-truth.json").read_text())["type"]
    assert types["n_types"] == 2 and set(types["criterion"]) == {"1", "2", "3"}
    named = {}
    for pid, entry in types["participants"].items():
        named.setdefault(truth[pid], set()).add(entry["type"])
    assert all(len(v) == 1 for v in named.values()) and named["efficient"] != named["safe"]
    assert (tmp_path / "cramped_room.csv").exists()
