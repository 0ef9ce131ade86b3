"""Atomic output files: write to a temporary file beside the target, then rename.

The file ends up with the permissions ``open()`` would have given it (``0o666`` less the
umask), not the ``0o600`` of `tempfile.mkstemp`, so that colleagues can read what coadapt
writes wherever the umask lets them.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from pathlib import Path

_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows.

    Example:
      >>> 0 <= current_umask() <= 0o777
      True
    """
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    # Elsewhere the only way to read it is to set it; 0o077 keeps any file another thread
    # creates in that instant private rather than world-writable.
    with _UMASK_LOCK:
        old = os.umask(0o077)
        os.umask(old)
    return old


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in the target's directory; rename it to ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left untouched. The
    finished file gets mode ``0o666 & ~umask``, as a file made by ``open()`` would.

    Example:
      >>> import tempfile, pathlib
      >>> target = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
      >>> with atomic_path(target) as tmp:
      ...     _ = pathlib.Path(tmp).write_text("done")
      >>> target.read_text()
      'done'
      >>> oct(target.stat().st_mode & 0o777) == oct(0o666 & ~current_umask())
      True
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        # after the writer, which may have replaced the file rather than written into it
        os.chmod(tmp, 0o666 & ~current_umask())
        with open(tmp, "rb") as f:  # the data is on disk before the name points at it
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
