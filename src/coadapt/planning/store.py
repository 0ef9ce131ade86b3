"""Policies on disk: a `Solution` as an ``.npz`` of plain arrays (read with ``allow_pickle=False``)."""

from __future__ import annotations

import numpy as np

from coadapt._atomic import atomic_path


def save_solution(solution, momdp, path) -> None:
    """Write ``solution`` (and the MOMDP's labels) to ``path`` atomically.

    Every field becomes an array: nested NamedTuples (the lattice, the grid, or the
    point-based sets) are stored as ``nodes.<field>`` (``nodes.lower.vectors``, ...) with
    their type's name beside them, strings as unicode arrays; nothing is pickled.

    Example:
      >>> import tempfile, os
      >>> from coadapt.planning import tiger_momdp, solve
      >>> m = tiger_momdp()
      >>> sol = solve(m, resolution=4, progress=False)
      >>> path = os.path.join(tempfile.mkdtemp(), "tiger.npz")
      >>> save_solution(sol, m, path)
      >>> load_solution(path).method == sol.method
      True
    """
    arrays = {}
    _flatten(solution, "", arrays)
    for name in ("state_labels", "action_labels", "hidden_labels", "observation_labels"):
        labels = getattr(momdp, name, ())
        if labels:
            arrays[f"momdp.{name}"] = np.array([str(v) for v in labels])
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def _flatten(value, prefix: str, arrays: dict) -> None:
    for name, v in value._asdict().items():
        if v is None:
            continue
        if hasattr(v, "_asdict"):
            arrays[f"{prefix}{name}.__type__"] = np.array(type(v).__name__)
            _flatten(v, f"{prefix}{name}.", arrays)
        else:
            arrays[f"{prefix}{name}"] = np.asarray(v)


def _types() -> dict:
    from coadapt.planning.lattice import Lattice
    from coadapt.planning.point_based import LowerSet, PointBounds, UpperSet
    from coadapt.planning.solve import BeliefGrid

    return {cls.__name__: cls for cls in (Lattice, BeliefGrid, PointBounds, LowerSet, UpperSet)}


def _build(cls, prefix: str, files: dict, types: dict):
    fields = {}
    for name in cls._fields:
        key = f"{prefix}{name}"
        if f"{key}.__type__" in files:
            fields[name] = _build(types[str(files[f"{key}.__type__"])], f"{key}.", files, types)
        elif key in files:
            v = files[key]
            fields[name] = v.item() if v.ndim == 0 else v
        else:
            fields[name] = None
    return cls(**fields)


def load_solution(path):
    """Read a `Solution` written by `save_solution` (lattice, grid or point-based)."""
    from coadapt.planning.solve import Solution

    with np.load(path, allow_pickle=False) as data:
        files = dict(data.items())
    return _build(Solution, "", files, _types())
