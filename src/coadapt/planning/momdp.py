"""The `MOMDP` type: a mixed-observability MDP as a NamedTuple of arrays.

The world state ``x`` is observed, the value ``y`` (a person's adaptability or type,
or in general any hidden state) is not (Ong et al. 2010). One step from ``(x, y)``
under robot action ``a``:

1. a *branch* ``k`` is drawn with ``P(k | x, y, a) = branch_prob[x, a, k, y]``; the
   observed state becomes ``x' = successor[x, a, k]`` (for BAM the branch is the
   human's action, which the next observed state reveals);
2. the hidden value moves, ``P(y' | x, a, k, y) = hidden_transition[x, a, k, y, y']``
   (``None``: it is static, as alpha or a type is);
3. an observation ``o`` is emitted, ``P(o | x', a, y') = observation[x', a, y', o]``
   (``O = 1`` when ``x'`` says all there is to see).

A general POMDP is the case ``X = 1``, ``K = 1``. Within one ``(x, a)`` the
successors of branches with non-zero probability must be distinct (merge them
otherwise), so that seeing ``x'`` identifies the branch.

Letters: X observed states, Y hidden values, A robot actions, K branches per
(x, a), O observations.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import numpy as np


class MOMDP(NamedTuple):
    """A mixed-observability MDP (see the module docstring for the step).

    Attributes:
      successor: int32 ``[X, A, K]`` observed next state of each branch.
      branch_prob: float ``[X, A, K, Y]`` P(branch | x, a, y); sums to 1 over K.
      observation: float ``[X, A, Y, O]`` P(o | x', a, y'), indexed by the *next* state.
      reward: float ``[X, A, Y]`` expected immediate reward of action a in (x, y).
      terminal: bool ``[X]`` absorbing states of value zero.
      discount: float ``[]``.
      initial_state: int32 ``[]`` the observed start state.
      initial_belief: float ``[Y]`` the prior over the hidden value.
      hidden_transition: float ``[X, A, K, Y, Y]`` or ``None`` when y is static.
      state_labels, action_labels, hidden_labels, observation_labels: names for
        export and reports (tuples of str; not traced).
    """

    successor: jax.Array
    branch_prob: jax.Array
    observation: jax.Array
    reward: jax.Array
    terminal: jax.Array
    discount: jax.Array
    initial_state: jax.Array
    initial_belief: jax.Array
    hidden_transition: Optional[jax.Array] = None
    state_labels: tuple = ()
    action_labels: tuple = ()
    hidden_labels: tuple = ()
    observation_labels: tuple = ()

    @property
    def num_states(self) -> int:
        return self.successor.shape[0]

    @property
    def num_actions(self) -> int:
        return self.successor.shape[1]

    @property
    def num_branches(self) -> int:
        return self.successor.shape[2]

    @property
    def num_hidden(self) -> int:
        return self.branch_prob.shape[3]

    @property
    def num_observations(self) -> int:
        return self.observation.shape[3]


def validate_momdp(m: MOMDP, atol: float = 1e-5) -> None:
    """Raise ``ValueError`` naming the first field that breaks the contract."""
    x, a, k = np.shape(m.successor)
    y = np.shape(m.branch_prob)[-1]
    o = np.shape(m.observation)[-1]
    expect = {
        "branch_prob": (x, a, k, y),
        "observation": (x, a, y, o),
        "reward": (x, a, y),
        "terminal": (x,),
        "initial_belief": (y,),
    }
    if m.hidden_transition is not None:
        expect["hidden_transition"] = (x, a, k, y, y)
    for name, shape in expect.items():
        if np.shape(getattr(m, name)) != shape:
            raise ValueError(f"MOMDP.{name}: shape {np.shape(getattr(m, name))}, expected {shape}")
    succ = np.asarray(m.successor)
    if succ.min() < 0 or succ.max() >= x:
        raise ValueError(f"MOMDP.successor: values must lie in 0..{x - 1}")
    checks = [("branch_prob", np.asarray(m.branch_prob).sum(axis=2)), ("observation", np.asarray(m.observation).sum(axis=3)),
              ("initial_belief", np.asarray(m.initial_belief).sum())]
    if m.hidden_transition is not None:
        checks.append(("hidden_transition", np.asarray(m.hidden_transition).sum(axis=4)))
    for name, total in checks:
        if not np.allclose(total, 1.0, atol=atol):
            raise ValueError(f"MOMDP.{name}: probabilities do not sum to one (worst: {np.abs(total - 1).max():.3g})")
    bp = np.asarray(m.branch_prob)
    live = bp.max(axis=3) > 0  # [X, A, K]
    for xi, ai in zip(*np.nonzero(live.sum(axis=2) > 1)):
        s = succ[xi, ai][live[xi, ai]]
        if len(np.unique(s)) != len(s):
            raise ValueError(f"MOMDP.successor: state {xi}, action {ai} has two live branches to the same state (merge them)")
    if not 0.0 <= float(m.discount) < 1.0:
        raise ValueError(f"MOMDP.discount must be in [0, 1), got {float(m.discount)}")
