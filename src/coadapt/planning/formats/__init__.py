"""Model files for other POMDP solvers: Cassandra ``.pomdp`` and POMDPX (SARSOP).

``read_model`` picks the reader from the file's first non-blank character (``<``: POMDPX);
``write_model`` the writer from ``fmt``. Readers raise `FormatError` (a ``ValueError``)
naming the file and the line or element that is wrong.
"""

from __future__ import annotations

from coadapt.planning.formats.errors import FormatError
from coadapt.planning.formats.joint import flatten_momdp
from coadapt.planning.formats.pomdp import read_pomdp, write_pomdp
from coadapt.planning.formats.pomdpx import read_pomdpx, write_pomdpx
from coadapt.planning.momdp import MOMDP

__all__ = ["FormatError", "flatten_momdp", "read_model", "read_pomdp", "read_pomdpx", "write_model",
           "write_pomdp", "write_pomdpx"]


def read_model(path) -> MOMDP:
    """Read a ``.pomdp`` or POMDPX file, telling them apart by content.

    Args:
      path: the file.

    Returns:
      The MOMDP.

    Raises:
      FormatError: the file is malformed (or cannot be decoded).
      OSError: the file cannot be opened.

    Example:
      >>> read_model("tests/data/tiger.pomdp").num_hidden
      2
    """
    with open(path, "rb") as f:
        head = f.read(4096).lstrip()
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:].lstrip()
    return read_pomdpx(path) if head.startswith(b"<") else read_pomdp(path)


def write_model(momdp: MOMDP, path, fmt: str) -> None:
    """Write ``momdp`` to ``path`` as ``fmt`` (``"pomdp"`` or ``"pomdpx"``), atomically.

    Example:
      >>> import pathlib, tempfile
      >>> p = pathlib.Path(tempfile.mkdtemp()) / "tiger.pomdpx"
      >>> write_model(read_model("tests/data/tiger.pomdp"), p, "pomdpx")
      >>> read_model(p).num_actions
      3
    """
    writers = {"pomdp": write_pomdp, "pomdpx": write_pomdpx}
    if fmt not in writers:
        raise ValueError(f"unknown format {fmt!r}; expected 'pomdp' or 'pomdpx'")
    writers[fmt](momdp, path)
