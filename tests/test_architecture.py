"""The import order of docs/architecture.md holds: a module imports only from its own level or below."""

import ast
import pathlib

SRC = pathlib.Path(__file__).resolve().parents[1] / "src" / "coadapt"
LEVELS = {"errors": 0, "_atomic": 0, "cache": 0, "pytrees": 0, "logs": 1, "tasks": 2, "models": 3, "inference": 4, "planning": 4,
          "robots": 5, "studies": 6, "cli": 7}
SIBLINGS_APART = {("inference", "planning"), ("planning", "inference")}  # same level, independent of each other


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_import_goes_down_the_order():
    bad = []
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC.parent).with_suffix("")
        me = _package(".".join(rel.parts))
        if me not in LEVELS:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("coadapt"):
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names if node.module == "coadapt"]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.startswith("coadapt")]
            for name in names:
                other = _package(name)
                if other in LEVELS and (LEVELS[other] > LEVELS[me] or (me, other) in SIBLINGS_APART):
                    bad.append(f"{rel}: imports {name}")
    assert not bad, "\n".join(bad)


def test_no_private_name_crosses_a_subpackage():
    bad = []
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC.parent).with_suffix("")
        me = _package(".".join(rel.parts))
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("coadapt."):
                if _package(node.module) == me:
                    continue
                for a in node.names:
                    if a.name.startswith("_") or any(p.startswith("_") and p != "__init__" for p in node.module.split(".")[2:]):
                        bad.append(f"{rel}: from {node.module} import {a.name}")
    assert not bad, "\n".join(bad)
