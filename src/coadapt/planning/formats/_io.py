"""Shared helpers for the writers: exact numbers and safe names."""

from __future__ import annotations

import re

import numpy as np

_RESERVED = {"discount", "values", "states", "actions", "observations", "start", "include", "exclude",
             "uniform", "identity", "reward", "cost", "null", "t", "o", "r"}


def fmt(v) -> str:
    """The shortest positional decimal that reads back as the same float (no exponent)."""
    return np.format_float_positional(float(v), unique=True, trim="0")


def names(labels, n: int, prefix: str) -> list:
    """``n`` distinct identifiers ``[A-Za-z][A-Za-z0-9_-]*`` from ``labels`` (or ``prefix0``...)."""
    raw = list(labels) if len(labels) == n else [f"{prefix}{i}" for i in range(n)]
    out, seen = [], set()
    for i, label in enumerate(raw):
        s = re.sub(r"[^A-Za-z0-9_-]", "_", str(label).strip()) or f"{prefix}{i}"
        if not s[0].isalpha():
            s = f"{prefix}{s}"
        if s.lower() in _RESERVED:
            s = f"{s}_"
        base, j = s, 1
        while s in seen:
            s, j = f"{base}_{j}", j + 1
        seen.add(s)
        out.append(s)
    return out
