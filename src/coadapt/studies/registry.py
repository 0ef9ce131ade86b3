"""The studies `coadapt study NAME` runs: one line per study, ``name -> "module:function"``.

Each function takes ``participants`` and ``seed`` (keywords) and returns SPEC 9's JSON object.
"""

from __future__ import annotations

import importlib

TABLES = {"anticipation": "coadapt.studies.anticipation:table"}  # studies whose cells are nested print their own table
MEASURES = ("goal1_share", "share", "mean")  # the figure of a cell, by study

STUDIES = {
    "anticipation": "coadapt.studies.anticipation:anticipation_study",
    "cross-training": "coadapt.studies.cross_training:cross_training_study",
    "mutual-adaptation": "coadapt.studies.mutual_adaptation:mutual_adaptation_study",
    "oscillation": "coadapt.studies.oscillation:oscillation_study",
}


def run_study(name: str, participants: int | None = None, seed: int = 0) -> dict:
    """Run the study ``name`` (``participants=None``: the study's default).

    Raises:
      InputError: an unknown study (the message lists the known ones).

    Example:
      >>> run_study("no-such-study")
      Traceback (most recent call last):
      ...
      coadapt.errors.InputError: unknown study 'no-such-study' (expected one of: anticipation, cross-training, mutual-adaptation, oscillation)
    """
    from coadapt.errors import InputError

    if name not in STUDIES:
        raise InputError(f"unknown study {name!r} (expected one of: {', '.join(sorted(STUDIES))})")
    module, function = STUDIES[name].split(":")
    study = getattr(importlib.import_module(module), function)
    return study(seed=int(seed)) if participants is None else study(participants=int(participants), seed=int(seed))


def table(name: str, result: dict) -> str:
    """The study's cells beside the paper's figures, one row per cell (what ``coadapt study`` prints).

    The cells are the block whose keys hold the paper's (``robots``, ``misread``, ``similarity``).

    Example:
      >>> print(table("x", {"misread": {"1": {"share": 0.4, "ci95": [0.3, 0.5]}}, "paper": {"1": 0.23}}))
      misread: share by memory k
      x                   study  95% interval      paper
      1                   0.400  [0.300, 0.500]    0.230
    """
    if name in TABLES:
        module, function = TABLES[name].split(":")
        return getattr(importlib.import_module(module), function)(result)
    paper = result.get("paper", {})
    key, block = next(((k, v) for k, v in result.items() if k != "paper" and isinstance(v, dict) and set(paper) <= set(v)),
                      ("", {}))
    measure = next((m for values in block.values() for m in MEASURES if m in values), "")
    lines = [f"{name:<18} {'study':>6}  {'95% interval':<16} {'paper':>6}"]
    if key:
        lines.insert(0, f"{key}: {measure}" + (" by memory k" if key == "misread" else ""))
    for cell, values in block.items():
        figure = next((values[m] for m in MEASURES if m in values), float("nan"))
        lo, hi = values.get("ci95", (float("nan"), float("nan")))
        ref = f"{paper[cell]:.3f}" if cell in paper else "-"
        interval = f"[{lo:.3f}, {hi:.3f}]"
        lines.append(f"{cell:<18} {figure:6.3f}  {interval:<16} {ref:>6}")
    return "\n".join(lines)
