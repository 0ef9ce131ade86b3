"""`FormatError`: a model file that cannot be read, with the place that is wrong."""

from __future__ import annotations

from typing import Optional

from coadapt.errors import InputError


class FormatError(InputError):
    """A malformed model file; the message names the file, line or element, and the fault.

    Args:
      path: the file as the user named it.
      message: what is wrong.
      line: 1-based line number, when the format has lines (Cassandra ``.pomdp``).

    Example:
      >>> str(FormatError("tiger.pomdp", "unknown state 'tiger-middle'", line=12))
      "tiger.pomdp:12: unknown state 'tiger-middle'"
    """

    def __init__(self, path, message: str, line: Optional[int] = None):
        self.path = str(path)
        self.line = line
        self.reason = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")
