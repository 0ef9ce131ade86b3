"""JAX's persistent compilation cache for coadapt: compiled samplers and solvers reused across processes.

The command line turns it on (in ``$COADAPT_CACHE_DIR``, default ``~/.cache/coadapt/jax``,
or ``$XDG_CACHE_HOME/coadapt/jax``); ``COADAPT_CACHE_DIR=off`` or ``--no-cache`` turns it
off. In a notebook or script call `enable_compilation_cache` once, before the first fit.
Entries are keyed by JAX on the program, the JAX version and the device, so a stale entry is
never used; deleting the folder is always safe.
"""

from __future__ import annotations

import os
from pathlib import Path

OFF = ("off", "0", "none", "false")


def default_cache_dir() -> Path | None:
    """The cache folder from ``$COADAPT_CACHE_DIR`` / ``$XDG_CACHE_HOME``; None when turned off."""
    value = os.environ.get("COADAPT_CACHE_DIR")
    if value is not None:
        return None if value.strip().lower() in OFF else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "coadapt" / "jax"


def enable_compilation_cache(path=None, min_compile_seconds: float = 0.0) -> Path | None:
    """Store compiled programs (those that took at least ``min_compile_seconds``) in ``path``.

    Args:
      path: the folder (default `default_cache_dir`); created if needed.
      min_compile_seconds: skip programs that compile faster (0: keep all; the eager
        operations of a fit are many small programs that together take seconds).

    Returns:
      The folder in use, or None when the cache is off or the folder cannot be created.

    Example:
      >>> import tempfile
      >>> enable_compilation_cache(tempfile.mkdtemp()) is not None
      True
      >>> disable_compilation_cache()
    """
    import jax

    folder = default_cache_dir() if path is None else Path(path).expanduser()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


def disable_compilation_cache() -> None:
    """Stop using the persistent cache in this process.

    JAX opens its cache once per process; resetting it makes the next compilation look at the
    (now unset) folder again instead of the one already opened.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    jax.config.update("jax_compilation_cache_dir", None)
    compilation_cache.reset_cache()
