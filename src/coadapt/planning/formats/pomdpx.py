"""POMDPX (the APPL/SARSOP XML format): read into and write from a MOMDP.

Supported when reading: ``<Discount>``; ``<StateVar vnamePrev vnameCurr fullyObs>``
(several: the ``fullyObs="true"`` ones, in order, form the observed state ``x`` as their
product, the others the hidden ``y``), ``<ObsVar>`` (several: their product; none: one
dummy observation), exactly one ``<ActionVar>``, ``<RewardVar>`` (several: summed), each
with ``<ValueEnum>`` or ``<NumValues>`` (values ``s0``.., ``o0``.., ``a0``..);
``<InitialStateBelief>``, ``<StateTransitionFunction>`` (parents: the action, previous
and current state variables), ``<ObsFunction>`` (parents: the action and current state
variables) and ``<RewardFunction>`` (parents: the action, previous and current state
variables; a dependence on the next state is averaged under the transition), all as
``<Parameter type="TBL">`` tables (see `_tables`). Not supported: ``type="DD"``
decision diagrams, rewards that depend on observations, ``<TerminalStateReward>``, and a
start that is uncertain about the fully observed variables.

Observed states that are zero-reward self-loops leaving ``y`` unchanged under every
action are read as ``terminal``.
"""

from __future__ import annotations

import itertools
import os
import xml.etree.ElementTree as ET

import numpy as np

from coadapt._atomic import atomic_path
from coadapt.planning.formats._io import fmt, names
from coadapt.planning.formats._tables import read_table
from coadapt.planning.formats.errors import FormatError
from coadapt.planning.formats.joint import absorb_terminals, as_numpy, hidden_or_identity, momdp_from_blocks
from coadapt.planning.momdp import MOMDP


def read_pomdpx(path) -> MOMDP:
    """Read a POMDPX file as a MOMDP (fully observed variables -> ``x``, the rest -> ``y``).

    The joint ``P(x', y' | x, y, a)`` (the product of the transition tables, formed one
    ``(a, x)`` at a time) is split into one branch per next observed state ``x'`` reachable
    from ``(x, a)`` (ascending order),
    ``K`` the most over ``(x, a)``; ``hidden_transition`` is ``P(y' | x, y, a, x')``, or
    ``None`` when that is the identity everywhere.

    Args:
      path: the file.

    Returns:
      The MOMDP (numpy float64 arrays); labels are the values' names (``_``-joined over
      several variables).

    Raises:
      FormatError: ``file: <Tag> for 'name': what is wrong``.

    Example:
      >>> import pathlib, tempfile
      >>> import numpy as np
      >>> from coadapt.planning.formats import read_pomdp
      >>> tiger = read_pomdp(pathlib.Path("tests/data/tiger.pomdp"))
      >>> p = pathlib.Path(tempfile.mkdtemp()) / "tiger.pomdpx"
      >>> write_pomdpx(tiger, p)
      >>> bool(np.allclose(read_pomdpx(p).reward, tiger.reward))
      True
    """
    root = _parse(path)
    fail = lambda msg: _raise(path, msg)  # noqa: E731
    try:
        discount = float(root.findtext("Discount"))
    except (TypeError, ValueError):
        fail("<Discount> is missing or not a number")
    if not 0.0 <= discount < 1.0:
        fail(f"<Discount> must be in [0, 1), got {discount}")
    var = root.find("Variable")
    if var is None:
        fail("missing <Variable>")
    for tag in ("TerminalStateRewardFunction",):
        if root.find(tag) is not None:
            fail(f"<{tag}> is not supported")
    states = [(e.get("vnamePrev"), e.get("vnameCurr"), (e.get("fullyObs") or "false").strip().lower() == "true",
               _values(path, e, e.get("vnameCurr"), "s")) for e in var.findall("StateVar")]
    obs_vars = [(e.get("vname"), _values(path, e, e.get("vname"), "o")) for e in var.findall("ObsVar")]
    actions = [(e.get("vname"), _values(path, e, e.get("vname"), "a")) for e in var.findall("ActionVar")]
    rewards = [e.get("vname") for e in var.findall("RewardVar")]
    if not states:
        fail("<Variable> has no <StateVar>")
    if len(actions) != 1:
        fail(f"<Variable> must have exactly one <ActionVar>, found {len(actions)}")
    if any(not p or not c for p, c, _, _ in states):
        fail("<StateVar> needs vnamePrev and vnameCurr")
    states = [s for s in states if s[2]] + [s for s in states if not s[2]]  # observed first
    observed = [s for s in states if s[2]]
    hidden = [s for s in states if not s[2]]
    action = actions[0][0]
    domains = {action: actions[0][1]}
    for p, c, _, vals in states:
        domains[p] = domains[c] = vals
    domains.update(dict(obs_vars))
    domains.update({r: ("-",) for r in rewards})
    all_names = [action] + [n for s in states for n in s[:2]] + [o for o, _ in obs_vars] + rewards
    if len(set(all_names)) != len(all_names) or None in all_names:
        fail("variable names in <Variable> must be present and distinct")
    prev = [s[0] for s in states]
    curr = [s[1] for s in states]
    obs_names = [o for o, _ in obs_vars]

    def section(tag, child, vars_, parents, is_func=False, once=True):
        sec = root.find(tag)
        tables = [] if sec is None else [read_table(path, e, domains, is_func=is_func, allowed_vars=vars_,
                                                    allowed_parents=parents) for e in sec.findall(child)]
        if once:
            seen = [v for t in tables for v in t.variables]
            for v in vars_:
                if seen.count(v) != 1:
                    what = "no" if not seen.count(v) else "more than one"
                    fail(f"<{tag}> has {what} <{child}> for '{v}'")
        return tables

    init = section("InitialStateBelief", "CondProb", prev, prev)
    trans = section("StateTransitionFunction", "CondProb", curr, [action] + prev + curr)
    obs = section("ObsFunction", "CondProb", obs_names, [action] + curr)
    rew = section("RewardFunction", "Func", rewards, [action] + prev + curr, is_func=True, once=False)

    axis = {n: i for i, n in enumerate([action] + prev + curr + obs_names)}
    size = lambda vs: int(np.prod([len(domains[v]) for v in vs]))  # noqa: E731
    a_n, x_n, y_n = size([action]), size(s[0] for s in observed), size(s[0] for s in hidden)
    o_n = size(obs_names)

    def product(tables, out, fixed=None):
        """The product of ``tables`` summed onto the axes ``out``, at the values ``fixed`` (name -> index)."""
        fixed = fixed or {}
        ops = []
        for t in tables:
            keep = [n for n in t.axes if n not in fixed]
            ops += [t.values[tuple(fixed.get(n, slice(None)) for n in t.axes)], [axis[n] for n in keep]]
        ops += [x for n in out for x in (np.ones(len(domains[n])), [axis[n]])]
        return np.einsum(*ops, [axis[n] for n in out], optimize=True)

    hidden_prev = [s[0] for s in hidden]
    obs_prev = [s[0] for s in observed]
    obs_sizes = [len(domains[n]) for n in obs_prev]

    def at(names_, index):  # each variable's value at the flat index over their product
        return dict(zip(names_, np.unravel_index(index, obs_sizes) if names_ else ()))

    obs_curr = [s[1] for s in observed]
    hidden_curr = [s[1] for s in hidden]

    def block(a, x):  # {x': P(x', y' | x, y, a) [Y, Y']} at the x' that some y reaches
        here = {action: a, **at(obs_prev, x)}
        px = product(trans, hidden_prev + obs_curr, here).reshape(y_n, x_n)
        if not np.allclose(px.sum(axis=1), 1.0, atol=1e-6):
            fail("<StateTransitionFunction>: the joint next-state distribution does not sum to one "
                 "(a cycle among current-time parents?)")
        return {int(n): product(trans, hidden_prev + hidden_curr, {**here, **at(obs_curr, n)}).reshape(y_n, y_n)
                for n in np.nonzero(px.max(axis=0) > 0)[0]}

    observation = product(obs, [action] + curr + obs_names).reshape(a_n, x_n, y_n, o_n)
    reward = np.zeros((a_n, x_n, y_n))
    for t in rew:
        if any(n in curr for n in t.axes):  # a dependence on the next state, averaged under the transition
            for a in range(a_n):
                for x in range(x_n):
                    reward[a, x] += product(trans + [t], hidden_prev, {action: a, **at(obs_prev, x)}).reshape(y_n)
        else:
            reward += product([t], [action] + prev).reshape(a_n, x_n, y_n)
    belief = product(init, prev).reshape(x_n, y_n)
    start = np.nonzero(belief.sum(axis=1) > 1e-12)[0]
    if len(start) != 1:
        fail(f"<InitialStateBelief>: the fully observed variables must start in one known state "
             f"({len(start)} have non-zero probability)")

    def labels(vs):
        return tuple("_".join(c) for c in itertools.product(*[domains[v] for v in vs])) if vs else ()

    return momdp_from_blocks(block, observation, reward, belief, discount, static_to_none=True, detect_terminal=True,
                            state_labels=labels([s[0] for s in observed]), action_labels=tuple(domains[action]),
                            hidden_labels=labels([s[0] for s in hidden]), observation_labels=labels(obs_names))


def write_pomdpx(momdp: MOMDP, path) -> None:
    """Write a MOMDP as POMDPX for SARSOP (atomically).

    The observed state is one ``fullyObs="true"`` StateVar ``x_0``/``x_1`` (left out when
    ``X = 1``), the hidden value one StateVar ``y_0``/``y_1`` (left out when ``Y = 1`` and
    ``X > 1``), observations the ObsVar ``obs`` (a single value ``none`` when ``O = 1``),
    actions the ActionVar ``action``, reward the RewardVar ``reward`` over
    ``(action, x_0, y_0)``. ``y_1`` is the identity of ``y_0`` when ``y`` is static, depends
    on ``(action, x_0, y_0)`` when its move does not depend on the branch, and otherwise
    also on ``x_1``. Terminal states are written as zero-reward self-loops.

    Args:
      momdp: the model.
      path: the output file.

    Example:
      >>> import pathlib, tempfile
      >>> from coadapt.planning.formats import read_pomdp
      >>> tiger = read_pomdp(pathlib.Path("tests/data/tiger.pomdp"))
      >>> p = pathlib.Path(tempfile.mkdtemp()) / "tiger.pomdpx"
      >>> write_pomdpx(tiger, p)
      >>> "<ObsVar vname=\\"obs\\">" in p.read_text()
      True
    """
    m = absorb_terminals(as_numpy(momdp))
    x_n, a_n, k_n, y_n, o_n = m.num_states, m.num_actions, m.num_branches, m.num_hidden, m.num_observations
    succ, bp = m.successor, np.asarray(m.branch_prob, np.float64)
    xn, yn, an = names(m.state_labels, x_n, "x"), names(m.hidden_labels, y_n, "y"), names(m.action_labels, a_n, "a")
    on = names(m.observation_labels, o_n, "o") if o_n > 1 else ["none"]
    has_x, has_y = x_n > 1, y_n > 1 or x_n == 1
    X = lambda x: [xn[x]] if has_x else []  # noqa: E731
    Yd = ["-"] if has_y else []

    root = ET.Element("pomdpx", {"version": "1.0", "id": "coadapt",
                                 "xmlns:xsi": "http://www.w3.org/2001/XMLSchema-instance",
                                 "xsi:noNamespaceSchemaLocation": "pomdpx.xsd"})
    ET.SubElement(root, "Description").text = "written by coadapt"
    ET.SubElement(root, "Discount").text = fmt(m.discount)
    var = ET.SubElement(root, "Variable")
    for on_, base, vals in ((has_x, "x", xn), (has_y, "y", yn)):
        if on_:
            sv = ET.SubElement(var, "StateVar", {"vnamePrev": f"{base}_0", "vnameCurr": f"{base}_1",
                                                 "fullyObs": "true" if base == "x" else "false"})
            ET.SubElement(sv, "ValueEnum").text = " ".join(vals)
    ET.SubElement(ET.SubElement(var, "ObsVar", {"vname": "obs"}), "ValueEnum").text = " ".join(on)
    ET.SubElement(ET.SubElement(var, "ActionVar", {"vname": "action"}), "ValueEnum").text = " ".join(an)
    ET.SubElement(var, "RewardVar", {"vname": "reward"})
    prev = (["x_0"] if has_x else []) + (["y_0"] if has_y else [])

    init = ET.SubElement(root, "InitialStateBelief")
    if has_x:
        _cond(init, "x_0", ["null"], [(["-"], np.eye(x_n)[int(m.initial_state)])])
    if has_y:
        _cond(init, "y_0", ["null"], [(["-"], m.initial_belief)])

    stf = ET.SubElement(root, "StateTransitionFunction")
    live = bp.max(axis=3) > 0  # [X, A, K]
    if has_x:
        rows = [([an[a], xn[x]] + Yd + [xn[succ[x, a, k]]], bp[x, a, k])
                for a in range(a_n) for x in range(x_n) for k in range(k_n) if live[x, a, k]]
        _cond(stf, "x_1", ["action"] + prev, rows)
    if has_y:
        hid = hidden_or_identity(m)
        hid = np.where((bp > 0)[..., None], hid, np.eye(y_n))  # rows of impossible branches: identity
        first = np.argmax(bp > 0, axis=2)  # [X, A, Y] first branch possible from y
        hbar = np.take_along_axis(hid, first[:, :, None, :, None], axis=2)[:, :, 0]  # [X, A, Y, Y]
        same = np.where((bp > 0)[..., None], np.isclose(hid, hbar[:, :, None], rtol=0, atol=1e-12), True).all()
        if np.allclose(hbar, np.eye(y_n), rtol=0, atol=1e-12) and same:
            _cond(stf, "y_1", ["y_0"], [(["-", "-"], "identity")])
        elif same:
            rows = [r for a in range(a_n) for x in range(x_n) for r in _square(yn, [an[a]] + X(x), [], hbar[x, a])]
            _cond(stf, "y_1", ["action"] + prev, rows)
        else:
            rows = [(["*", "*", "-", "*", "-"], "identity")]
            rows += [r for a in range(a_n) for x in range(x_n) for k in range(k_n) if live[x, a, k]
                     for r in _square(yn, [an[a], xn[x]], [xn[succ[x, a, k]]], hid[x, a, k])]
            _cond(stf, "y_1", ["action"] + prev + ["x_1"], rows)

    nxt = (["x_1"] if has_x else []) + (["y_1"] if has_y else [])
    obs_rows = [([an[a]] + X(x) + Yd + ["-"], m.observation[x, a] if has_y else m.observation[x, a, 0])
                for a in range(a_n) for x in range(x_n)]
    _cond(ET.SubElement(root, "ObsFunction"), "obs", ["action"] + nxt, obs_rows)
    func = ET.SubElement(ET.SubElement(root, "RewardFunction"), "Func")
    ET.SubElement(func, "Var").text = "reward"
    ET.SubElement(func, "Parent").text = " ".join(["action"] + prev)
    param = ET.SubElement(func, "Parameter", {"type": "TBL"})
    for a in range(a_n):
        for x in range(x_n):
            r = m.reward[x, a] if has_y else m.reward[x, a, :1]
            _entry(param, [an[a]] + X(x) + Yd, r, "ValueTable")
    ET.indent(root)
    text = '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)


def _cond(parent, var, parents, rows):
    cp = ET.SubElement(parent, "CondProb")
    ET.SubElement(cp, "Var").text = var
    ET.SubElement(cp, "Parent").text = " ".join(parents)
    param = ET.SubElement(cp, "Parameter", {"type": "TBL"})
    for inst, table in rows:
        _entry(param, inst, table, "ProbTable")


def _square(yn, before, between, matrix):
    """The entries of one ``P(y_1 | y_0)`` block: ``identity``, one entry per non-zero when it is
    sparse (RockSample's rock moves: a dense table would be 65,536 numbers per ``(a, x)``), or dense."""
    y_n = len(yn)
    if np.allclose(matrix, np.eye(y_n), rtol=0, atol=1e-12):
        return [(before + ["-"] + between + ["-"], "identity")]
    nonzero = np.argwhere(matrix != 0)
    if len(nonzero) * 8 > y_n * y_n:
        return [(before + ["-"] + between + ["-"], matrix)]
    return [(before + [yn[i]] + between + [yn[j]], matrix[i, j]) for i, j in nonzero]


def _entry(param, inst, table, tag):
    e = ET.SubElement(param, "Entry")
    ET.SubElement(e, "Instance").text = " ".join(inst)
    ET.SubElement(e, tag).text = table if isinstance(table, str) else " ".join(fmt(v) for v in np.ravel(table))


def _parse(path):
    try:
        root = ET.parse(os.fspath(path)).getroot()
    except ET.ParseError as e:
        raise FormatError(path, f"not well-formed XML ({e.msg if hasattr(e, 'msg') else e})", e.position[0]) from None
    for el in root.iter():
        if isinstance(el.tag, str) and "}" in el.tag:
            el.tag = el.tag.split("}", 1)[1]
    if root.tag != "pomdpx":
        _raise(path, f"the root element is <{root.tag}>, expected <pomdpx>")
    return root


def _values(path, elem, name, prefix):
    where = f"<{elem.tag}> '{name}'"
    enum, num = elem.findtext("ValueEnum"), elem.findtext("NumValues")
    if enum is not None:
        vals = tuple(enum.split())
    elif num is not None:
        try:
            n = int(num)
        except ValueError:
            _raise(path, f"{where}: <NumValues> '{num.strip()}' is not an integer")
        vals = tuple(f"{prefix}{i}" for i in range(n))
    else:
        _raise(path, f"{where}: needs <ValueEnum> or <NumValues>")
    if not vals:
        _raise(path, f"{where}: has no values")
    if len(set(vals)) != len(vals) or {"*", "-"} & set(vals):
        _raise(path, f"{where}: values must be distinct and not '*' or '-'")
    return vals


def _raise(path, msg):
    raise FormatError(path, msg)
