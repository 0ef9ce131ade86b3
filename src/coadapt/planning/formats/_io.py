"""Shared helpers for the writers: atomic file output, exact numbers, safe names."""

from __future__ import annotations

import os
import re
import tempfile

import numpy as np

_RESERVED = {"discount", "values", "states", "actions", "observations", "start", "include", "exclude",
             "uniform", "identity", "reward", "cost", "null", "t", "o", "r"}


def atomic_write(path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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
