"""Between a MOMDP and its joint (flat) tables over ``s = (x, y)``.

``flatten_momdp`` turns a MOMDP into the equivalent plain POMDP (``X = 1``, ``K = 1``)
whose states are the pairs ``(x, y)`` (x-major) and whose observations are the pairs
``(x', o)``; ``momdp_from_blocks`` goes the other way, splitting the joint transition
``P(x', y' | x, y, a)`` (one ``(a, x)`` block at a time) into branches (one per reachable ``x'``).

Letters: X observed states, Y hidden values, A actions, K branches, O observations.
"""

from __future__ import annotations

import numpy as np

from coadapt.planning.momdp import MOMDP


def as_numpy(m: MOMDP) -> MOMDP:
    """The same MOMDP with every array field a numpy array."""
    arrays = {f: None if getattr(m, f) is None else np.asarray(getattr(m, f)) for f in MOMDP._fields[:9]}
    return m._replace(**arrays)


def hidden_or_identity(m: MOMDP) -> np.ndarray:
    """``hidden_transition`` as an array ``[X, A, K, Y, Y]`` (identity when it is ``None``)."""
    if m.hidden_transition is not None:
        return np.asarray(m.hidden_transition, dtype=np.float64)
    x, a, k = np.shape(m.successor)
    return np.broadcast_to(np.eye(m.num_hidden), (x, a, k, m.num_hidden, m.num_hidden)).copy()


def absorb_terminals(m: MOMDP) -> MOMDP:
    """Replace each terminal state's rows by a zero-reward self-loop (same values), terminal off."""
    m = as_numpy(m)
    term = np.asarray(m.terminal, dtype=bool)
    if not term.any():
        return m
    succ, bp, rew = m.successor.copy(), np.array(m.branch_prob, dtype=np.float64), np.array(m.reward, dtype=np.float64)
    xs = np.nonzero(term)[0]
    succ[xs] = xs[:, None, None]
    bp[xs] = 0.0
    bp[xs, :, 0, :] = 1.0
    rew[xs] = 0.0
    h = None
    if m.hidden_transition is not None:
        h = np.array(m.hidden_transition, dtype=np.float64)
        h[xs] = np.eye(m.num_hidden)
    return m._replace(successor=succ, branch_prob=bp, reward=rew, hidden_transition=h,
                      terminal=np.zeros_like(term))


def joint_transition(m: MOMDP) -> np.ndarray:
    """``P(x', y' | x, y, a)`` as ``[A, X, Y, X, Y]`` (terminal states not special-cased)."""
    x_n = m.num_states
    onehot = np.eye(x_n)[np.asarray(m.successor)]  # [X, A, K, X']
    return np.einsum("xakn,xaky,xakyz->axynz", onehot, np.asarray(m.branch_prob, np.float64), hidden_or_identity(m))


def flatten_momdp(m: MOMDP) -> MOMDP:
    """The equivalent plain POMDP: states ``(x, y)`` x-major, observations ``(x', o)``.

    ``T((x', y') | (x, y), a) = sum_k [succ[x, a, k] = x'] P(k | x, a, y) P(y' | x, a, k, y)``,
    ``O((x', o) | (x'', y'), a) = [x'' = x'] P(o | x', a, y')``, ``R((x, y), a) = reward[x, a, y]``;
    terminal states become zero-reward self-loops. Labels are ``"<x>_<y>"`` and ``"<x'>_<o>"``
    (just ``y`` and ``o`` when ``X = 1``).

    Args:
      m: any MOMDP.

    Returns:
      A MOMDP with ``X = 1``, ``K = 1``, ``Y = X * Y``, ``O = X * O`` and numpy fields.

    Example:
      >>> import numpy as np
      >>> from coadapt.planning.momdp import MOMDP
      >>> m = MOMDP(successor=np.array([[[1]], [[0]]]), branch_prob=np.ones((2, 1, 1, 1)),
      ...           observation=np.ones((2, 1, 1, 1)), reward=np.array([[[1.0]], [[0.0]]]),
      ...           terminal=np.zeros(2, bool), discount=np.array(0.9), initial_state=np.array(0),
      ...           initial_belief=np.ones(1))
      >>> f = flatten_momdp(m)
      >>> f.hidden_transition[0, 0, 0]
      array([[0., 1.],
             [1., 0.]])
    """
    m = absorb_terminals(m)
    x_n, a_n, y_n, o_n = m.num_states, m.num_actions, m.num_hidden, m.num_observations
    s_n = x_n * y_n
    trans = joint_transition(m).reshape(a_n, s_n, s_n)
    obs = np.zeros((a_n, x_n, y_n, x_n, o_n))
    for x in range(x_n):
        obs[:, x, :, x, :] = m.observation[x]
    obs = obs.reshape(a_n, s_n, x_n * o_n)
    reward = np.asarray(m.reward, np.float64).transpose(1, 0, 2).reshape(a_n, s_n)
    belief = np.zeros(s_n)
    x0 = int(m.initial_state)
    belief[x0 * y_n:(x0 + 1) * y_n] = m.initial_belief
    xl = _labels(m.state_labels, x_n, "x")
    yl = _labels(m.hidden_labels, y_n, "y")
    ol = _labels(m.observation_labels, o_n, "o")
    pair = (lambda a, b: b) if x_n == 1 else (lambda a, b: f"{a}_{b}")
    return MOMDP(
        successor=np.zeros((1, a_n, 1), np.int32),
        branch_prob=np.ones((1, a_n, 1, s_n)),
        observation=obs[None],
        reward=reward[None],
        terminal=np.zeros(1, bool),
        discount=np.asarray(m.discount, np.float64),
        initial_state=np.asarray(0, np.int32),
        initial_belief=belief,
        hidden_transition=trans[None, :, None],
        state_labels=(),
        action_labels=tuple(m.action_labels),
        hidden_labels=tuple(pair(a, b) for a in xl for b in yl),
        observation_labels=tuple(pair(a, b) for a in xl for b in ol),
    )


def momdp_from_blocks(block, obs, reward, belief0, discount, *, static_to_none=True, detect_terminal=False,
                      state_labels=(), action_labels=(), hidden_labels=(), observation_labels=()) -> MOMDP:
    """Split joint transition blocks into a MOMDP with one branch per reachable next observed state.

    The joint ``P(x', y' | x, y, a)`` is asked for one ``(a, x)`` at a time and only at the
    ``x'`` it reaches, so it is never held whole (``A X^2 Y^2`` numbers: 17 GB for
    RockSample(7,8)).

    Args:
      block: ``block(a, x)`` -> ``{x': [Y, Y']}`` P(x', y' | x, y, a) for every ``x'`` that
        some ``y`` reaches (with any others left out); summed over ``x'`` and ``y'``, one.
      obs: ``[A, X, Y, O]`` P(o | x', y', a).
      reward: ``[A, X, Y]`` expected immediate reward.
      belief0: ``[X, Y]`` initial joint belief; its ``x`` part must be a point mass
        (the caller checks).
      discount: the discount factor.
      static_to_none: set ``hidden_transition`` to ``None`` when it is the identity throughout.
      detect_terminal: mark as terminal the observed states that are zero-reward self-loops
        leaving ``y`` unchanged under every action.

    Returns:
      The MOMDP; branches of each ``(x, a)`` are the reachable ``x'`` in ascending order
      (padding branches have probability zero); where ``P(x' | x, y, a) = 0`` the hidden
      transition row is the identity.
    """
    a_n, x_n, y_n = reward.shape
    eye = np.eye(y_n)
    parts = {}  # (x, a) -> (next states [n], P(x' | y) [n, Y], hidden rows [n, Y, Y'] or None for identity)
    loops = np.ones(x_n, bool)
    for x in range(x_n):
        for a in range(a_n):
            b = {int(k): np.asarray(v, np.float64) for k, v in block(a, x).items()}
            nxt = np.array(sorted(k for k, v in b.items() if v.max(initial=0) > 0), np.int64)
            loops[x] &= x in b and np.allclose(b[x], eye, atol=1e-12)
            rows = np.stack([b[k] for k in nxt]) if len(nxt) else np.zeros((0, y_n, y_n))  # [n, Y, Y']
            p = rows.sum(axis=2)  # [n, Y]
            ok = p > 0
            hid = np.broadcast_to(eye, rows.shape).copy()
            hid[ok] = rows[ok] / p[ok][:, None]
            parts[x, a] = (nxt, p, None if np.allclose(hid, eye, atol=1e-12, rtol=0) else hid)
    k_n = max(1, max(len(v[0]) for v in parts.values()))
    succ = np.zeros((x_n, a_n, k_n), np.int32)
    bp = np.zeros((x_n, a_n, k_n, y_n))
    static = static_to_none and all(v[2] is None for v in parts.values())
    hid = None if static else np.broadcast_to(eye, (x_n, a_n, k_n, y_n, y_n)).copy()
    for (x, a), (nxt, p, rows) in parts.items():
        n = len(nxt)
        succ[x, a, :] = nxt[0] if n else x
        succ[x, a, :n] = nxt
        bp[x, a, :n] = p
        if hid is not None and rows is not None:
            hid[x, a, :n] = rows
    terminal = np.zeros(x_n, bool)
    if detect_terminal:
        terminal = loops & ~np.any(reward != 0, axis=(0, 2))
    x0 = int(np.argmax(belief0.sum(axis=1)))
    b0 = belief0[x0] / belief0[x0].sum()
    return MOMDP(successor=succ, branch_prob=bp, observation=np.ascontiguousarray(obs.transpose(1, 0, 2, 3)),
                 reward=np.ascontiguousarray(reward.transpose(1, 0, 2)), terminal=terminal,
                 discount=np.asarray(discount, np.float64), initial_state=np.asarray(x0, np.int32),
                 initial_belief=b0, hidden_transition=hid, state_labels=tuple(state_labels),
                 action_labels=tuple(action_labels), hidden_labels=tuple(hidden_labels),
                 observation_labels=tuple(observation_labels))


def _labels(labels, n, prefix):
    return tuple(labels) if len(labels) == n else tuple(f"{prefix}{i}" for i in range(n))
