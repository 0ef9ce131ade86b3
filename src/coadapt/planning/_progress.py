"""Progress lines on stderr from inside a jitted loop, every few sweeps, without leaving jit."""

from __future__ import annotations

import sys
from functools import partial

import jax


def _report(tag, sweep, residual, upper, lower):
    print(f"[coadapt solve/{tag}] sweep {int(sweep):5d}  residual {float(residual):.3e}  "
          f"upper {float(upper):.6g}  lower {float(lower):.6g}", file=sys.stderr, flush=True)


def progress(tag: str, every: int, i, residual, upper, lower):
    """Print a progress line when ``i % every == 0`` (``jax.debug.callback`` under ``lax.cond``); ``every <= 0``: never."""
    if every <= 0:
        return
    jax.lax.cond(i % every == 0, lambda: jax.debug.callback(partial(_report, tag), i, residual, upper, lower), lambda: None)
