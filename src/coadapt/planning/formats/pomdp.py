"""Cassandra's ``.pomdp`` format (pomdp-solve, SARSOP): read into and write from a MOMDP.

Supported: ``discount``, ``values: reward|cost``, ``states/actions/observations`` as a count
or a list of names (referenced by name or 0-based number), ``start:`` as a vector,
``uniform``, one state, or ``start include:`` / ``start exclude:`` lists; ``T:``, ``O:``,
``R:`` entries in all three forms (single entry, row, matrix) with ``*`` wildcards,
``identity`` and ``uniform`` matrices (``identity`` also for a square ``O``), and ``#``
comments. Later entries override earlier ones. Not supported: the ``reset`` extensions of
some solvers, and reading policies.

A plain POMDP is a MOMDP with ``X = 1``, ``K = 1``: the file's states are the hidden
values ``y``. Writing flattens a MOMDP (see `flatten_momdp`).
"""

from __future__ import annotations

import os
import re

import numpy as np

from coadapt._atomic import atomic_path
from coadapt.planning.formats._io import fmt, names
from coadapt.planning.formats.errors import FormatError
from coadapt.planning.formats.joint import flatten_momdp
from coadapt.planning.momdp import MOMDP

_KEYWORDS = {"discount", "values", "states", "actions", "observations", "start", "T", "O", "R"}
_ATOL = 1e-5
"""How far a T or O row may sum from one; rows within it are renormalised. Published files
round to six digits (six successors of 0.166667 sum to 1.000002 in SARSOP's Tag)."""


def read_pomdp(path) -> MOMDP:
    """Read a Cassandra ``.pomdp`` file as a MOMDP with ``X = 1``, ``K = 1``.

    ``hidden_transition[0, a, 0] = T(s' | s, a)``, ``observation[0, a] = O(o | s', a)``,
    ``reward[0, a, s] = sum_{s', o} T(s' | s, a) O(o | s', a) R(a, s, s', o)`` (negated for
    ``values: cost``), ``initial_belief`` the ``start`` distribution (uniform when absent).

    Args:
      path: the file.

    Returns:
      The MOMDP (numpy float64 arrays; labels from the names, ``()`` for counts).

    Raises:
      FormatError: ``file:line: what is wrong`` for syntax, unknown names, out-of-range
        numbers, or probabilities that do not sum to one.

    Example:
      >>> import pathlib, tempfile
      >>> p = pathlib.Path(tempfile.mkdtemp()) / "two.pomdp"
      >>> _ = p.write_text("discount: 0.9\\nstates: 2\\nactions: a\\nobservations: 1\\n"
      ...                  "T: a identity\\nO: * uniform\\nR: a : 1 : * : * 1.0\\n")
      >>> m = read_pomdp(p)
      >>> m.reward[0, 0].tolist(), m.initial_belief.tolist()
      ([0.0, 1.0], [0.5, 0.5])
    """
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise FormatError(path, f"not a text file ({e.reason})") from None
    return _Parser(path, text).parse()


def write_pomdp(momdp: MOMDP, path) -> None:
    """Write a MOMDP as an equivalent Cassandra ``.pomdp`` file (atomically).

    States are the pairs ``(x, y)`` x-major, observations the pairs ``(x', o)``; a MOMDP
    with ``X = 1`` is written as it is. Names come from the labels (made safe: letters,
    digits, ``_`` and ``-``) or are generated (``y0``, ``a0``, ``o0``).

    Args:
      momdp: the model.
      path: the output file.

    Example:
      >>> import pathlib, tempfile
      >>> import numpy as np
      >>> m = MOMDP(successor=np.zeros((1, 1, 1), int), branch_prob=np.ones((1, 1, 1, 2)),
      ...           observation=np.ones((1, 1, 2, 1)), reward=np.array([[[0.0, 1.0]]]),
      ...           terminal=np.zeros(1, bool), discount=np.array(0.9), initial_state=np.array(0),
      ...           initial_belief=np.array([0.5, 0.5]))
      >>> p = pathlib.Path(tempfile.mkdtemp()) / "out.pomdp"
      >>> write_pomdp(m, p)
      >>> read_pomdp(p).reward.tolist()
      [[[0.0, 1.0]]]
    """
    f = flatten_momdp(momdp)
    trans, obs, rew = f.hidden_transition[0, :, 0], f.observation[0], f.reward[0]
    a_n, s_n, o_n = trans.shape[0], trans.shape[1], obs.shape[2]
    sn, an, on = names(f.hidden_labels, s_n, "y"), names(f.action_labels, a_n, "a"), names(f.observation_labels, o_n, "o")
    out = ["# written by coadapt", f"discount: {fmt(f.discount)}", "values: reward",
           "states: " + " ".join(sn), "actions: " + " ".join(an), "observations: " + " ".join(on),
           "start: " + " ".join(fmt(p) for p in f.initial_belief), ""]
    for a in range(a_n):
        for s in range(s_n):
            out += _row("T", f"{an[a]} : {sn[s]}", trans[a, s], sn)
    out.append("")
    for a in range(a_n):
        for s in range(s_n):
            out += _row("O", f"{an[a]} : {sn[s]}", obs[a, s], on)
    out.append("")
    for a in range(a_n):
        for s in range(s_n):
            if rew[a, s] != 0:
                out.append(f"R: {an[a]} : {sn[s]} : * : * {fmt(rew[a, s])}")
    text = "\n".join(out) + "\n"
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)


def _row(tag, head, row, col_names):
    nz = np.nonzero(row)[0]
    if 3 * len(nz) < len(row):
        return [f"{tag}: {head} : {col_names[j]} {fmt(row[j])}" for j in nz]
    return [f"{tag}: {head}", " ".join(fmt(v) for v in row)]


class _Parser:
    """Recursive descent over ``(token, line)`` pairs; ``:`` is a token of its own."""

    def __init__(self, path, text):
        self.path = os.fspath(path)
        self.toks = [(t, i + 1) for i, line in enumerate(text.splitlines())
                     for t in re.findall(r":|[^\s:]+", line.split("#", 1)[0])]
        self.pos = 0
        self.discount, self.values, self.start = None, "reward", None
        self.dims = {}  # kind -> (count, names or None)
        self.T = self.O = None
        self.rewards = []  # (a, s, s2, o, values, axes used)

    # -- tokens ---------------------------------------------------------------------------
    def error(self, msg, line=None):
        if line is None:
            line = self.toks[min(self.pos, len(self.toks) - 1)][1] if self.toks else None
        raise FormatError(self.path, msg, line)

    def peek(self, k=0):
        i = self.pos + k
        return self.toks[i][0] if i < len(self.toks) else None

    def line(self):
        return self.toks[min(self.pos, len(self.toks) - 1)][1]

    def take(self):
        if self.pos >= len(self.toks):
            self.error("unexpected end of file")
        tok = self.toks[self.pos][0]
        self.pos += 1
        return tok

    def expect(self, what):
        tok = self.take()
        if tok != what:
            self.pos -= 1
            self.error(f"expected '{what}', got '{tok}'")

    def at_keyword(self):
        t, nxt = self.peek(), self.peek(1)
        return t in _KEYWORDS and (nxt == ":" or (t == "start" and nxt in ("include", "exclude")))

    def number(self, prob=False):
        tok = self.peek()
        if tok is None:
            self.error("expected a number, got end of file")
        try:
            v = float(tok)
        except ValueError:
            self.error(f"expected a number, got '{tok}'")
        if not np.isfinite(v):
            self.error(f"'{tok}' is not a finite number")
        if prob and not -_ATOL <= v <= 1 + _ATOL:
            self.error(f"probability {tok} is outside [0, 1]")
        self.pos += 1
        return v

    def numbers(self, n, prob=False):
        """``n`` numbers; too few (the next entry starts early) is reported at the first one."""
        line, k = self.line(), 0
        while k < n and self.peek(k) is not None and re.fullmatch(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?", self.peek(k)):
            k += 1
        if k < n:
            got = self.peek(k)
            after = "end of file" if got is None else f"'{got}'"
            self.error(f"expected {n} numbers, got {k} before {after}", line)
        return np.array([self.number(prob) for _ in range(n)])

    # -- names ----------------------------------------------------------------------------
    def size(self, kind):
        return self.dims[kind][0]

    def index(self, kind, tok):
        """An index or ``slice(None)`` for ``*``."""
        if tok == "*":
            return slice(None)
        n, labels = self.dims[kind]
        if re.fullmatch(r"\d+", tok):
            if int(tok) >= n:
                self.pos -= 1
                self.error(f"{kind} {tok} out of range 0..{n - 1}")
            return int(tok)
        if labels is None or tok not in labels:
            self.pos -= 1
            self.error(f"unknown {kind} '{tok}'")
        return labels.index(tok)

    def ref(self, kind):
        return self.index(kind, self.take())

    def label(self, kind, i):
        labels = self.dims[kind][1]
        return labels[i] if labels else str(i)

    # -- grammar --------------------------------------------------------------------------
    def parse(self) -> MOMDP:
        while self.pos < len(self.toks):
            if not self.at_keyword():
                self.error(f"expected a declaration or a T:, O:, R: entry, got '{self.peek()}'")
            kw = self.take()
            {"discount": self.p_discount, "values": self.p_values, "states": self.p_decl, "actions": self.p_decl,
             "observations": self.p_decl, "start": self.p_start, "T": self.p_trans, "O": self.p_obs,
             "R": self.p_reward}[kw](kw)
        return self.finish()

    def p_discount(self, _):
        self.expect(":")
        d = self.number()
        if not 0.0 <= d < 1.0:
            self.pos -= 1
            self.error(f"discount must be in [0, 1), got {d}")
        self.discount = d

    def p_values(self, _):
        self.expect(":")
        v = self.take()
        if v not in ("reward", "cost"):
            self.pos -= 1
            self.error(f"values must be 'reward' or 'cost', got '{v}'")
        self.values = v

    def p_decl(self, kw):
        kind = {"states": "state", "actions": "action", "observations": "observation"}[kw]
        if self.T is not None:
            self.error(f"'{kw}:' must come before the T:, O:, R: entries")
        self.expect(":")
        toks = []
        while self.peek() is not None and not self.at_keyword():
            toks.append(self.take())
        if len(toks) == 1 and re.fullmatch(r"\d+", toks[0]):
            if int(toks[0]) < 1:
                self.error(f"'{kw}:' needs at least one {kind}")
            self.dims[kind] = (int(toks[0]), None)
            return
        if not toks:
            self.error(f"'{kw}:' needs a count or a list of names")
        for t in toks:
            if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_\-]*", t):
                self.error(f"bad {kind} name '{t}' (a name starts with a letter)")
        if len(set(toks)) != len(toks):
            self.error(f"duplicate {kind} name in '{kw}:'")
        self.dims[kind] = (len(toks), toks)

    def need(self, *kinds):
        for k in kinds:
            if k not in self.dims:
                self.error(f"'{k}s:' must be declared first")

    def p_start(self, _):
        self.need("state")
        line, n = self.line(), self.size("state")
        if self.peek() in ("include", "exclude"):
            mode = self.take()
            self.expect(":")
            chosen = np.zeros(n, bool)
            while self.peek() is not None and not self.at_keyword():
                chosen[self.ref("state")] = True
            if mode == "exclude":
                chosen = ~chosen
            if not chosen.any():
                self.error(f"'start {mode}:' leaves no state", line)
            self.start = chosen / chosen.sum()
            return
        self.expect(":")
        tok = self.peek()
        if tok == "uniform":
            self.take()
            self.start = np.full(n, 1.0 / n)
            return
        if tok is not None and re.fullmatch(r"[A-Za-z][A-Za-z0-9_\-]*", tok) and not self.at_keyword():
            self.start = np.eye(n)[self.ref("state")]
            return
        vals = []
        while self.peek() is not None and not self.at_keyword():
            vals.append(self.number())
        if len(vals) == 1 and n > 1 and float(vals[0]).is_integer():
            if int(vals[0]) >= n:
                self.error(f"state {int(vals[0])} out of range 0..{n - 1}", line)
            self.start = np.eye(n)[int(vals[0])]
            return
        if len(vals) != n:
            self.error(f"start: expected {n} probabilities, got {len(vals)}", line)
        if min(vals) < -_ATOL or max(vals) > 1 + _ATOL:
            self.error("start probabilities must lie in [0, 1]", line)
        if abs(sum(vals) - 1) > _ATOL:
            self.error(f"start probabilities sum to {sum(vals):.6g}, expected 1", line)
        self.start = np.array(vals)

    def alloc(self):
        if self.T is None:
            self.need("state", "action", "observation")
            a, s, o = self.size("action"), self.size("state"), self.size("observation")
            self.T, self.O = np.zeros((a, s, s)), np.zeros((a, s, o))
            self.tline, self.oline = np.zeros((a, s), int), np.zeros((a, s), int)

    def matrix(self, rows, cols, allow_identity):
        tok = self.peek()
        if tok == "uniform":
            self.take()
            return np.full((rows, cols), 1.0 / cols)
        if tok == "identity":
            if not allow_identity or rows != cols:
                self.error("'identity' needs a square matrix")
            self.take()
            return np.eye(rows)
        return self.numbers(rows * cols, prob=True).reshape(rows, cols)

    def p_trans(self, _):
        self.alloc()
        self.p_prob(self.T, self.tline, "state")

    def p_obs(self, _):
        self.alloc()
        self.p_prob(self.O, self.oline, "observation")

    def p_prob(self, table, lines, col_kind):
        """``T: a [: s [: s' p | row]] | matrix`` and the same for ``O`` (columns: observations)."""
        line = self.line()
        self.expect(":")
        a = self.ref("action")
        s_n, c_n = table.shape[1], table.shape[2]
        if self.peek() == ":":
            self.take()
            s = self.ref("state")
            if self.peek() == ":":
                self.take()
                c = self.ref(col_kind)
                table[a, s, c] = self.number(prob=True)
            else:
                table[a, s, :] = self.matrix(1, c_n, False)[0]
            lines[a, s] = line
        else:
            table[a] = self.matrix(s_n, c_n, True)
            lines[a] = line

    def p_reward(self, _):
        """``R: a : s [: s' [: o v | row] | matrix]``; stored and applied per action at the end."""
        self.alloc()
        self.expect(":")
        a = self.ref("action")
        self.expect(":")
        s = self.ref("state")
        s_n, o_n = self.size("state"), self.size("observation")
        if self.peek() != ":":
            self.rewards.append((a, s, slice(None), slice(None), self.numbers(s_n * o_n).reshape(s_n, o_n), "so"))
            return
        self.take()
        s2 = self.ref("state")
        if self.peek() != ":":
            self.rewards.append((a, s, s2, slice(None), self.numbers(o_n), "o" if s2 == slice(None) else "so"))
            return
        self.take()
        o = self.ref("observation")
        used = ("s" if s2 != slice(None) else "") + ("o" if o != slice(None) else "")
        self.rewards.append((a, s, s2, o, self.number(), used))

    # -- checks and assembly --------------------------------------------------------------
    def finish(self) -> MOMDP:
        if self.discount is None:
            self.error("missing 'discount:'", self.toks[-1][1] if self.toks else None)
        self.alloc()
        for table, lines, what in ((self.T, self.tline, "T"), (self.O, self.oline, "O")):
            sums = table.sum(axis=2)
            bad = np.argwhere(np.abs(sums - 1) > _ATOL)
            if len(bad):
                a, s = bad[0]
                role = "start state" if what == "T" else "end state"
                msg = (f"{what} row for action '{self.label('action', a)}', {role} '{self.label('state', s)}' "
                       f"sums to {sums[a, s]:.6g}, expected 1")
                raise FormatError(self.path, msg, int(lines[a, s]) or None)
            table /= sums[:, :, None]
        reward = self.expected_reward()
        if self.values == "cost":
            reward = -reward
        s_n = self.size("state")
        a_n = self.size("action")
        start = self.start if self.start is not None else np.full(s_n, 1.0 / s_n)
        return MOMDP(
            successor=np.zeros((1, a_n, 1), np.int32),
            branch_prob=np.ones((1, a_n, 1, s_n)),
            observation=self.O[None],
            reward=reward[None],
            terminal=np.zeros(1, bool),
            discount=np.asarray(self.discount, np.float64),
            initial_state=np.asarray(0, np.int32),
            initial_belief=start,
            hidden_transition=self.T[None, :, None],
            state_labels=(),
            action_labels=tuple(self.dims["action"][1] or ()),
            hidden_labels=tuple(self.dims["state"][1] or ()),
            observation_labels=tuple(self.dims["observation"][1] or ()),
        )

    def expected_reward(self):
        """``[A, S]``: ``sum_{s', o} T O R``, building R per action only over the axes it uses."""
        a_n, s_n, _ = self.T.shape
        o_n = self.O.shape[2]
        out = np.zeros((a_n, s_n))
        for a in range(a_n):
            mine = [e for e in self.rewards if e[0] == a or e[0] == slice(None)]
            if not mine:
                continue
            use_s2 = any("s" in e[5] for e in mine)
            use_o = any("o" in e[5] for e in mine)
            r = np.zeros((s_n, s_n if use_s2 else 1, o_n if use_o else 1))
            for _, s, s2, o, v, form in mine:
                if form == "so" and np.ndim(v) == 2:
                    r[s] = v
                else:
                    r[s, s2, o] = v
            if use_o:
                inner = (r * self.O[a][None]).sum(axis=2)
            else:
                inner = r[:, :, 0] * self.O[a].sum(axis=1)[None, :]
            out[a] = (self.T[a] * inner).sum(axis=1)
        return out
