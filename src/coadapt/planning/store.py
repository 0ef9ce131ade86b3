"""Policies on disk: a `Solution` as an ``.npz`` of plain arrays (read with ``allow_pickle=False``)."""

from __future__ import annotations

import numpy as np

from coadapt._atomic import atomic_path


def save_solution(solution, momdp, path) -> None:
    """Write ``solution`` (and the MOMDP's labels) to ``path`` atomically.

    Every field becomes an array: nested NamedTuples (the lattice or grid) are stored as
    ``nodes.<field>``, strings as unicode arrays; nothing is pickled.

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
    for name, value in solution._asdict().items():
        if value is None:
            continue
        if hasattr(value, "_asdict"):
            arrays[f"{name}.__type__"] = np.array(type(value).__name__)
            for sub, v in value._asdict().items():
                arrays[f"{name}.{sub}"] = np.asarray(v)
        else:
            arrays[name] = np.asarray(value)
    for name in ("state_labels", "action_labels", "hidden_labels", "observation_labels"):
        labels = getattr(momdp, name, ())
        if labels:
            arrays[f"momdp.{name}"] = np.array([str(v) for v in labels])
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def load_solution(path):
    """Read a `Solution` written by `save_solution`."""
    from coadapt.planning.lattice import Lattice
    from coadapt.planning.solve import BeliefGrid, Solution

    types = {"Lattice": Lattice, "BeliefGrid": BeliefGrid}
    with np.load(path, allow_pickle=False) as data:
        files = dict(data.items())
    fields = {}
    for name in Solution._fields:
        if f"{name}.__type__" in files:
            cls = types[str(files[f"{name}.__type__"])]
            fields[name] = cls(**{f: files[f"{name}.{f}"] for f in cls._fields if f"{name}.{f}" in files})
        elif name in files:
            v = files[name]
            fields[name] = v.item() if v.ndim == 0 else v
        else:
            fields[name] = None
    return Solution(**fields)
