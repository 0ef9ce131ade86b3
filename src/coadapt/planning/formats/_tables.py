"""Dense numpy tables from POMDPX ``<CondProb>`` / ``<Func>`` elements (``type="TBL"``).

An ``<Entry>``'s ``<Instance>`` names one value per variable, parents first and then the
``<Var>`` variables; ``*`` applies the entry to every value of that variable, ``-`` makes
the table run over it (row-major over the ``-`` variables, the last fastest). A
``<ProbTable>`` may be ``identity`` (one ``-`` parent and the ``-`` child, same size) or
``uniform`` (over the ``-`` children). Later entries override earlier ones.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from coadapt.planning.formats.errors import FormatError


class Table(NamedTuple):
    """A dense factor: ``values`` has one axis per name in ``axes`` (parents, then vars)."""

    values: np.ndarray
    axes: tuple
    parents: tuple
    variables: tuple


def where(elem, var_text) -> str:
    return f"<{elem.tag}> for '{var_text}'"


def read_table(path, elem, domains: dict, *, is_func: bool, allowed_vars, allowed_parents) -> Table:
    """Parse one ``<CondProb>`` (``is_func=False``) or ``<Func>`` into a dense ``Table``.

    Args:
      path: the file, for messages.
      elem: the element.
      domains: variable name -> tuple of value names (every variable that may appear).
      is_func: a reward ``<Func>`` (``<ValueTable>``, no value axis for its ``<Var>``).
      allowed_vars / allowed_parents: names allowed in ``<Var>`` / ``<Parent>``; a name
        outside them but in ``domains`` is reported as not allowed there.
    """
    var_text = " ".join((elem.findtext("Var") or "").split())
    here = where(elem, var_text)

    def fail(msg):
        raise FormatError(path, f"{here}: {msg}")

    variables = tuple(var_text.split())
    if not variables:
        fail("missing <Var>")
    parents = tuple(t for t in (elem.findtext("Parent") or "").split() if t != "null")
    for v in variables:
        if v not in allowed_vars:
            fail(f"'{v}' is not a variable this section can define" if v in domains else f"unknown variable '{v}'")
    for p in parents:
        if p not in allowed_parents:
            fail(f"parent '{p}' is not allowed here" if p in domains else f"unknown parent '{p}'")
    axes = parents if is_func else parents + variables
    if len(set(axes)) != len(axes):
        fail("a variable appears twice in <Parent>/<Var>")
    sizes = [len(domains[v]) for v in axes]
    values = np.zeros(sizes)
    param = elem.find("Parameter")
    if param is None:
        fail("missing <Parameter>")
    if param.get("type", "TBL") != "TBL":
        fail(f"<Parameter type=\"{param.get('type')}\"> is not supported (only TBL)")
    tag = "ValueTable" if is_func else "ProbTable"
    for entry in param.findall("Entry"):
        inst = entry.findtext("Instance")
        toks = inst.split() if inst is not None else ["-"] * len(axes)
        shown = " ".join(toks)
        if len(toks) != len(axes):
            fail(f"instance '{shown}' names {len(toks)} values, expected {len(axes)} ({' '.join(axes) or 'none'})")
        index, dash = [], []
        for i, (t, v) in enumerate(zip(toks, axes)):
            if t in ("*", "-"):
                index.append(slice(None))
                if t == "-":
                    dash.append(i)
            elif t in domains[v]:
                index.append(domains[v].index(t))
            else:
                fail(f"instance '{shown}': unknown value '{t}' of '{v}'")
        table_text = entry.findtext(tag)
        if table_text is None:
            fail(f"instance '{shown}' has no <{tag}>")
        words = table_text.split()
        dash_shape = [sizes[i] for i in dash]
        keyword = words[0].lower() if len(words) == 1 else ""
        if keyword == "identity" and not is_func:
            child_dash = [i for i in dash if i >= len(parents)]
            if len(dash) != 2 or len(child_dash) != 1 or dash_shape[0] != dash_shape[1]:
                fail(f"instance '{shown}': 'identity' needs one '-' parent and the '-' child of the same size")
            block = np.eye(dash_shape[0])
        elif keyword == "uniform" and not is_func:
            n = int(np.prod([sizes[i] for i in dash if i >= len(parents)] or [1]))
            block = np.full(dash_shape, 1.0 / n)
        else:
            expect = int(np.prod(dash_shape)) if dash_shape else 1
            if len(words) != expect:
                fail(f"instance '{shown}' has {len(words)} values, expected {expect}")
            try:
                block = np.array([float(w) for w in words]).reshape(dash_shape)
            except ValueError:
                bad = next(w for w in words if not _is_float(w))
                fail(f"instance '{shown}': '{bad}' is not a number")
            if not np.all(np.isfinite(block)):
                fail(f"instance '{shown}': values must be finite")
            if not is_func and (block.min(initial=0) < -1e-9 or block.max(initial=0) > 1 + 1e-9):
                fail(f"instance '{shown}': probabilities must lie in [0, 1]")
        # Broadcast the '-' block over the '*' axes of the selected region.
        sel = [i for i, ix in enumerate(index) if isinstance(ix, slice)]
        shape = [sizes[i] if i in dash else 1 for i in sel]
        values[tuple(index)] = block.reshape(shape)
    if not is_func:
        total = values.sum(axis=tuple(range(len(parents), len(axes))))
        bad = np.argwhere(np.abs(total - 1) > 1e-6)
        if len(bad):
            combo = " ".join(domains[p][j] for p, j in zip(parents, bad[0])) or "-"
            fail(f"probabilities for '{combo}' sum to {total[tuple(bad[0])]:.6g}, expected 1")
    return Table(values, axes, parents, variables)


def _is_float(w):
    try:
        float(w)
        return True
    except ValueError:
        return False
