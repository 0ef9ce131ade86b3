"""The count lattice: the beliefs a static-hidden MOMDP can reach, indexed by integers.

When the hidden value is static, the belief after any history is
``b(y) ∝ prior(y) prod_t L_t(y)`` with ``L_t(y) = P(k_t, o_t | x_t, a_t, y)``. Up to a
constant factor (which the normalisation removes) most of these likelihood vectors are
uninformative (constant in ``y``) and the rest take few distinct values ``u_1..u_D``:
for BAM two, a disagreement step in which the human took the robot's mode action, and one
in which they kept their own. So every reachable belief is

    b_n(y) ∝ prior(y) prod_d u_d(y) ** n_d,      n in N^D,

and the belief MDP restricted to the reachable beliefs is an MDP on ``(x, n)``: exact,
with no interpolation. `find_lattice` detects the structure; counts are capped at ``N``,
and the nodes one step past the cap ("overflow", any ``n_d = N + 1``) get fixed values:
an upper bound (``b_n . V_mdp(x)``, the value of knowing y) in the upper iteration and,
in the lower one, the value of committing there to the best known-y optimal policy
(``max_j b_n . V_j(x)``, which the robot then does), so both bounds stay certified.

Letters: X observed states, Y hidden values, A robot actions, K branches, O observations,
D count dimensions, N lattice nodes (``(cap + 2) ** D`` with the overflow layer).
"""

from __future__ import annotations

import itertools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning.momdp import MOMDP


class Lattice(NamedTuple):
    """The count lattice of a static-hidden MOMDP.

    Attributes:
      classes: int32 ``[X, A, K, O]`` 0 for an uninformative step, ``d + 1`` for one whose
        likelihood is ``∝ units[d]``.
      units: float ``[D, Y]`` the distinct informative likelihood vectors, max-normalised.
      counts: int32 ``[N, D]`` the counts of each node (node 0 is the prior).
      beliefs: float ``[N, Y]`` the belief at each node.
      shift: int32 ``[D + 1, N]`` the node after one step of each class (overflow stays).
      overflow: bool ``[N]`` nodes past the cap (some count = cap + 1).
    """

    classes: jax.Array
    units: jax.Array
    counts: jax.Array
    beliefs: jax.Array
    shift: jax.Array
    overflow: jax.Array

    @property
    def num_dims(self) -> int:
        return self.units.shape[0]

    @property
    def side(self) -> int:
        """Nodes per count axis: ``cap + 2``."""
        return int(round(self.counts.shape[0] ** (1.0 / max(self.num_dims, 1))))

    @property
    def cap(self) -> int:
        return self.side - 2


def likelihoods(m: MOMDP) -> np.ndarray:
    """float64 ``[X, A, K, O, Y]``: ``P(k, o | x, a, y) = branch_prob * observation(x'_k)``."""
    succ = np.asarray(m.successor)  # [X, A, K]
    obs = np.asarray(m.observation, np.float64)  # [X', A, Y, O]
    a = np.arange(m.num_actions)[None, :, None]
    obs_next = obs[succ, a]  # [X, A, K, Y, O]
    lik = np.asarray(m.branch_prob, np.float64)[..., None] * obs_next  # [X, A, K, Y, O]
    return np.moveaxis(lik, 3, 4)  # [X, A, K, O, Y]


def find_lattice(m: MOMDP, cap: int, max_dims: int = 3, decimals: int = 9) -> Optional[Lattice]:
    """Detect the count lattice of ``m``; ``None`` when y moves or there are too many classes.

    Args:
      m: the MOMDP.
      cap: the largest count kept per axis (``N`` in the module docstring).
      max_dims: give up (return ``None``) above this many distinct informative vectors.
      decimals: likelihood vectors equal to this many decimals (after max-normalising)
        are the same class (its vector is the members' mean). Keep it fine: a coarse
        grouping would merge vectors that differ and put the lattice beliefs, and with
        them the bounds, off by as much.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.planning.builders import bam_momdp
      >>> lat = find_lattice(bam_momdp(table_carrying()), cap=10)
      >>> lat.num_dims, lat.counts.shape
      (2, (144, 2))
    """
    if m.hidden_transition is not None:
        return None
    lik = likelihoods(m)  # [X, A, K, O, Y]
    live = (lik.max(axis=-1) > 0) & ~np.asarray(m.terminal)[:, None, None, None]
    top = np.where(live, lik.max(axis=-1), 1.0)
    unit = lik / top[..., None]
    informative = live & (unit.min(axis=-1) < 1.0 - 10.0 ** (-decimals))
    rows = np.round(unit[informative], decimals)
    uniq, inverse = (np.unique(rows, axis=0, return_inverse=True) if rows.size else (np.zeros((0, m.num_hidden)), np.zeros(0, int)))
    num_dims = uniq.shape[0]
    if num_dims > max_dims:
        return None
    classes = np.zeros(live.shape, np.int32)
    classes[informative] = np.asarray(inverse).reshape(-1) + 1
    # exact (unrounded) representative of each class: the mean of its members
    units = np.stack([unit[informative][np.asarray(inverse).reshape(-1) == d].mean(axis=0) for d in range(num_dims)]) if num_dims else uniq
    side = cap + 2
    counts = np.array(list(itertools.product(range(side), repeat=num_dims)), np.int32).reshape(-1, num_dims)
    prior = np.asarray(m.initial_belief, np.float64)
    with np.errstate(divide="ignore"):
        logb = np.repeat(np.log(prior)[None, :], len(counts), axis=0)
        for d in range(num_dims):  # n * log u with 0 * log 0 = 0 (a zero likelihood that never happened)
            logu = np.log(np.maximum(units[d], 0.0))
            logb = logb + np.where(counts[:, d : d + 1] > 0, counts[:, d : d + 1] * np.where(np.isfinite(logu), logu, 0.0), 0.0)
            logb = np.where((counts[:, d : d + 1] > 0) & ~np.isfinite(logu)[None, :], -np.inf, logb)
    top = logb.max(axis=1, keepdims=True)
    dead = ~np.isfinite(top[:, 0])  # unreachable nodes (a zero likelihood everywhere): any belief
    beliefs = np.exp(logb - np.where(np.isfinite(top), top, 0.0))
    beliefs[dead] = prior
    beliefs /= beliefs.sum(axis=1, keepdims=True)
    strides = side ** np.arange(num_dims - 1, -1, -1)
    flat = counts @ strides if num_dims else np.zeros(len(counts), np.int64)
    overflow = (counts == side - 1).any(axis=1)
    shift = [flat]
    for d in range(num_dims):
        step = np.where(counts[:, d] < side - 1, strides[d], 0)
        shift.append(np.where(overflow, flat, flat + step))
    return Lattice(
        classes=jnp.asarray(classes),
        units=jnp.asarray(units, jnp.float32),
        counts=jnp.asarray(counts),
        beliefs=jnp.asarray(beliefs, jnp.float32),
        shift=jnp.asarray(np.stack(shift), jnp.int32),
        overflow=jnp.asarray(overflow),
    )


def node_index(lattice: Lattice, counts):
    """The node of ``counts [D]``, clipped to the cap (beyond it the policy acts as at the cap)."""
    side = lattice.side
    strides = jnp.asarray(side ** np.arange(lattice.num_dims - 1, -1, -1), jnp.int32)
    return (jnp.clip(counts, 0, side - 2) * strides).sum().astype(jnp.int32)
