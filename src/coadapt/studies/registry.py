"""The studies `coadapt study NAME` runs: one line per study, ``name -> "module:function"``.

Each function takes ``participants`` and ``seed`` (keywords) and returns SPEC 9's JSON object.
"""

from __future__ import annotations

import importlib

STUDIES = {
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
      coadapt.errors.InputError: unknown study 'no-such-study' (expected one of: cross-training, mutual-adaptation, oscillation)
    """
    from coadapt.errors import InputError

    if name not in STUDIES:
        raise InputError(f"unknown study {name!r} (expected one of: {', '.join(sorted(STUDIES))})")
    module, function = STUDIES[name].split(":")
    study = getattr(importlib.import_module(module), function)
    return study(seed=int(seed)) if participants is None else study(participants=int(participants), seed=int(seed))
