"""Jitted value iteration of a MOMDP's belief MDP, with certified bounds.

Two solvers share one interface, `solve`:

* ``"lattice"`` (static hidden value, few distinct likelihood vectors; see
  `coadapt.planning.lattice`): value iteration over ``(x, n)``, the observed state and
  the counts that index every reachable belief exactly. Two value tables are iterated
  together: ``U`` from above (``U_0 = b . V_mdp``, the value of knowing y) and ``W`` from
  below (``W_0 = max_j b . V_j``, the value of committing now to the best known-y optimal
  policy ``sigma_j``). Every ``U_n`` bounds ``V*`` from above (the Bellman operator is
  monotone and ``T U_0 <= U_0``); every ``W_n`` satisfies ``W_n <= T W_n``, so the policy
  greedy in ``W_n`` has value ``>= W_n`` (its lower bound, certified without a separate
  evaluation). Nodes past the cap keep ``U_0`` and ``W_0``: there the robot commits.
  Float32 rounding (about 1e-7 relative) is the only slack in these certificates.
* ``"grid"`` (any MOMDP): value iteration over a Freudenthal grid on the belief simplex
  (`coadapt.planning.grid`), successors' values by barycentric interpolation. Started
  from ``U_0 = b . V_mdp``, every iterate at the grid points bounds ``V*`` from above,
  and by convexity so does its interpolation at any belief. The policy (one-step
  lookahead on ``U``) is evaluated by `coadapt.planning.evaluate`.

* ``"point"`` (any MOMDP, any size of belief): point-based value iteration at sampled
  reachable beliefs (`coadapt.planning.point_based`): alpha vectors from below, sawtooth over
  the fast informed bound from above, until the target gap or the time limit.

``"auto"`` takes the lattice where there is one, the grid where a grid of resolution at least
4 fits the memory limit, and point-based value iteration otherwise. Before any heavy work
`solve` prints its estimate (nodes, memory, work per sweep); a method asked for by name that
cannot fit ``memory_limit`` is refused at once (``ValueError``) with the reason and what to use.

The lattice and the grid also report the Bellman residual ``r``: ``|V* - V_{n+1}| <= gamma r / (1 - gamma)``.
Progress goes to stderr every ``progress_every`` sweeps from inside the loop
(``jax.debug.callback`` under ``lax.cond``), without leaving jit in between.

Letters: X observed states, Y hidden values, A robot actions, K branches, O observations,
N nodes (lattice nodes or grid points ``G``), C successor-belief classes.
"""

from __future__ import annotations

import itertools
import sys
import time
from functools import partial
from typing import NamedTuple, Optional, Union

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning import grid as grid_mod
from coadapt.planning._progress import progress as _progress
from coadapt.planning.alpha import grid_lower_bound, work_per_sweep
from coadapt.planning.lattice import Lattice, find_lattice
from coadapt.planning.lattice_vi import lattice_tables, lattice_value_iteration
from coadapt.planning.mdp import arrays_only, mdp_values, policy_values
from coadapt.planning.momdp import MOMDP
from coadapt.planning.scale import chunked_map, num_chunks, pad_axis0, padded_size, shard_states, state_mesh


class BeliefGrid(NamedTuple):
    """The Freudenthal grid a ``"grid"`` solution lives on.

    Attributes:
      points: ``[G, Y]`` grid beliefs.
      classes: int32 ``[X, A, K, O]`` successor-belief class of each (x, a, k, o).
      matrices: ``[C, Y, Y]`` ``b' ∝ b @ matrices[c]`` for each class.
      index: int32 ``[C, G, Y]`` interpolation vertices of each grid point's successor.
      weight: ``[C, G, Y]`` their barycentric weights.
      prob: ``[X, A, K, O, Y]`` ``P(k, o | x, a, y)`` summed over ``y'``.
    """

    points: jax.Array
    classes: jax.Array
    matrices: jax.Array
    index: jax.Array
    weight: jax.Array
    prob: jax.Array

    @property
    def resolution(self) -> int:
        """M: the grid's points are multiples of ``1 / M``."""
        pts = np.asarray(self.points)
        return int(round(1.0 / pts[pts > 1e-9].min()))


class Solution(NamedTuple):
    """A solved MOMDP.

    Attributes:
      method: ``"lattice"``, ``"grid"`` or ``"point"``.
      upper: ``[X, N]`` upper bounds of ``V*`` at the nodes (point: the upper points' values).
      lower: ``[X, N]`` (lattice) certified lower bounds of the policy's value; ``None`` (grid).
      q: ``[X, N, A]`` the Q values the policy is greedy in (lattice: backed up from
        ``lower``; grid: from ``upper``; point: ``[X, Y, A]`` the fast informed bound at the
        corners, the policy acting by its alpha vectors' actions).
      value: the value at the initial belief (lattice: the policy's certified value;
        grid: the interpolated grid value).
      upper_bound: certified upper bound of ``V*`` at the initial belief.
      lower_bound: certified lower bound there: of the policy's value (lattice; so also of
        ``V*``) or of ``V*`` only (grid, from alpha-vector backups, `coadapt.planning.alpha`;
        NaN when not computed; the grid policy's own value: `evaluate_policy`).
      residual: last Bellman residual (sup norm of the upper table).
      sweeps: sweeps run.
      seconds: wall time of the whole solve, compilation included.
      nodes: the `Lattice`, `BeliefGrid` or (point) `coadapt.planning.point_based.PointBounds`.
      commit_policies: (lattice) int32 ``[J, X]`` the known-y optimal policies the robot
        commits to past the cap.
      commit_values: (lattice) ``[J, X, Y]`` their values (lower bounds) per hidden value.
    """

    method: str
    upper: jax.Array
    lower: Optional[jax.Array]
    q: jax.Array
    value: float
    upper_bound: float
    lower_bound: float
    residual: float
    sweeps: int
    seconds: float
    nodes: Union[Lattice, BeliefGrid]
    commit_policies: Optional[jax.Array] = None
    commit_values: Optional[jax.Array] = None

    @property
    def gap(self) -> float:
        """``(upper_bound - lower_bound) / |lower_bound|``: how far the bounds leave ``V*`` open (NaN without a lower bound)."""
        return (self.upper_bound - self.lower_bound) / max(abs(self.lower_bound), 1e-12)


# --- the Freudenthal-grid solver ---------------------------------------------------------


def _transition_matrices(m: MOMDP) -> np.ndarray:
    """float64 ``[X, A, K, O, Y, Y']``: ``P(k, y', o | x, a, y)``."""
    x, a, k, y = np.shape(m.branch_prob)
    bp = np.asarray(m.branch_prob, np.float64)
    trans = np.broadcast_to(np.eye(y), (x, a, k, y, y)) if m.hidden_transition is None else np.asarray(m.hidden_transition, np.float64)
    obs = np.asarray(m.observation, np.float64)[np.asarray(m.successor), np.arange(a)[None, :, None]]  # [X, A, K, Y', O]
    mat = bp[..., :, None] * trans  # [X, A, K, Y, Y']
    return mat[:, :, :, None] * np.moveaxis(obs, 4, 3)[:, :, :, :, None, :]  # [X, A, K, O, Y, Y']


def belief_grid(m: MOMDP, resolution: int, dtype=jnp.float32, decimals: int = 6) -> BeliefGrid:
    """Precompute the grid, the successor-belief classes and their interpolation tables."""
    mats = _transition_matrices(m)
    x, a, k, o, y, _ = mats.shape
    prob = mats.sum(axis=-1)  # [X, A, K, O, Y]
    scale = mats.reshape(x, a, k, o, -1).max(axis=-1)
    unit = mats / np.where(scale > 0, scale, 1.0)[..., None, None]
    flat = unit.reshape(-1, y * y)
    _, inverse = np.unique(np.round(flat, decimals), axis=0, return_inverse=True)
    inverse = np.asarray(inverse).reshape(-1)
    classes = inverse.reshape(x, a, k, o).astype(np.int32)
    # each class's matrix is the mean of its (unrounded) members: the rounding only groups them, and a
    # rounded matrix would move every successor belief and break the upper bound (by ~1e-4 on tiger)
    uniq = np.zeros((inverse.max() + 1, y * y))
    np.add.at(uniq, inverse, flat)
    uniq /= np.bincount(inverse)[:, None]
    points = grid_mod.grid_points(y, resolution)
    nxt = grid_mod.successor_beliefs(points, uniq.reshape(-1, y, y))  # [C, G, Y']
    idx, w = grid_mod.interpolate_many(jnp.asarray(nxt.reshape(-1, y), jnp.float64 if jax.config.jax_enable_x64 else jnp.float32), resolution)
    c, g = nxt.shape[:2]
    return BeliefGrid(
        jnp.asarray(points, dtype), jnp.asarray(classes), jnp.asarray(uniq.reshape(-1, y, y), dtype),
        jnp.asarray(idx).reshape(c, g, y), jnp.asarray(w, dtype).reshape(c, g, y), jnp.asarray(prob, dtype),
    )


class _GridArrays(NamedTuple):
    succ: jax.Array  # int32 [X, A, K]
    classes: jax.Array  # int32 [X, A, K, O]
    index: jax.Array  # int32 [C, G, Y]
    weight: jax.Array  # [C, G, Y]
    prob: jax.Array  # [X, A, K, O, G] P(k, o | x, g, a)
    reward: jax.Array  # [X, A, G]
    terminal: jax.Array  # bool [X]
    upper0: jax.Array  # [X, G]
    discount: jax.Array


def _grid_backup(arr: _GridArrays, v, chunks: int = 1, two_stage: bool = False):
    """``[X, G] -> [X, A, G]``: one-step lookahead at every grid point, interpolated successors.

    ``two_stage`` (when ``C G Y X`` fits in memory): first interpolate every state's values at
    every class's successor beliefs, ``I[c, x', g] = sum_j w[c, g, j] V[x', idx[c, g, j]]`` (row
    gathers of ``X`` contiguous values), then gather rows ``I[class, x'_k]`` of ``G`` values; on
    CPU this is far faster than one scalar gather per (x, a, k, o, g, j).
    """
    x_all, g = v.shape

    if two_stage:
        def interpolate_block(v_block):  # [Xb, G] -> [C, Xb, G]
            vt = v_block.T  # [G, Xb]: a vertex's values over states are a contiguous row
            num_c, _, num_y = arr.index.shape
            if num_c * num_y > _UNROLL:
                rows = vt[arr.index]  # [C, G, Y, Xb]
                return jnp.moveaxis((arr.weight[..., None] * rows).sum(axis=2), 2, 1)
            out = []
            for c in range(num_c):  # unrolled row gathers, as in stage two: about ten times faster on CPU
                acc = 0.0
                for j in range(num_y):
                    acc = acc + arr.weight[c, :, j, None] * jnp.take(vt, arr.index[c, :, j], axis=0, mode="clip")
                out.append(acc.T)
            return jnp.stack(out)

        if chunks == 1:
            interp = interpolate_block(v)  # [C, X, G]
        else:  # stage one in blocks of successor states too
            blocks = jax.lax.map(interpolate_block, v.reshape(chunks, x_all // chunks, g))  # [B, C, Xb, G]
            interp = jnp.moveaxis(blocks, 0, 1).reshape(-1, x_all, g)
        table = interp.reshape(-1, g)  # [C X, G]

        def block(succ, classes, prob, reward):
            _, a, k, o = classes.shape
            if a * k * o > _UNROLL:
                nxt = table[classes * x_all + succ[..., None]]  # [Xb, A, K, O, G]
                return reward + arr.discount * (prob * nxt).sum(axis=(2, 3))
            qs = []
            for ai in range(a):  # unrolled row gathers fuse with the arithmetic (a batched gather does not)
                acc = 0.0
                for ki, oi in itertools.product(range(k), range(o)):
                    rows = jnp.take(table, classes[:, ai, ki, oi] * x_all + succ[:, ai, ki], axis=0, mode="clip")  # [Xb, G]
                    acc = acc + prob[:, ai, ki, oi] * rows
                qs.append(reward[:, ai] + arr.discount * acc)
            return jnp.stack(qs, axis=1)
    else:
        flat_v = v.reshape(-1)

        def block(succ, classes, prob, reward):
            flat = succ[:, :, :, None, None, None] * g + arr.index[classes]  # [Xb, A, K, O, G, Y]
            nxt = (arr.weight[classes] * flat_v[flat]).sum(-1)  # [Xb, A, K, O, G]
            return reward + arr.discount * (prob * nxt).sum(axis=(2, 3))

    return chunked_map(block, (arr.succ, arr.classes, arr.prob, arr.reward), chunks)


_UNROLL = 64  # up to this many (action, branch, observation) triples a sweep's gathers are unrolled


@partial(jax.jit, static_argnames=("max_sweeps", "progress_every", "chunks", "two_stage"))
def _grid_vi(arr: _GridArrays, x0, w0, i0, tol, max_sweeps: int, progress_every: int, chunks: int = 1, two_stage: bool = False):
    def value0(v):
        return (w0 * v[x0, i0]).sum()

    def sweep(carry):
        v, _, i = carry
        new = jnp.where(arr.terminal[:, None], 0.0, jnp.minimum(_grid_backup(arr, v, chunks, two_stage).max(axis=1), v))
        res = jnp.abs(new - v).max()
        _progress("grid", progress_every, i + 1, res, value0(new), jnp.nan)
        return new, res, i + 1

    inf = jnp.asarray(jnp.inf, arr.prob.dtype)
    v, res, sweeps = jax.lax.while_loop(lambda c: (c[2] < max_sweeps) & (c[1] > tol), sweep, (arr.upper0, inf, 0))
    q = jnp.moveaxis(_grid_backup(arr, v, chunks, two_stage), 1, 2)
    return v, q, res, sweeps


def _grid_arrays(m: MOMDP, grid: BeliefGrid, v_mdp, dtype, pad_to: int = 0) -> _GridArrays:
    work = np.dtype(dtype)  # precompute in the solve's dtype: these tables are the big ones
    points = np.asarray(grid.points, work)
    prob = np.einsum("gy,xakoy->xakog", points, np.asarray(grid.prob, work))
    reward = np.einsum("gy,xay->xag", points, np.asarray(m.reward, work))
    terminal = np.asarray(m.terminal)
    upper0 = np.einsum("gy,xy->xg", points, np.asarray(v_mdp, work))
    upper0[terminal] = 0.0
    succ, classes = np.asarray(m.successor), np.asarray(grid.classes)
    if pad_to > len(terminal):  # absorbing padding states of value 0 (for chunks and shards)
        extra = np.arange(len(terminal), pad_to)
        succ = pad_axis0(succ, pad_to, extra[:, None, None] * np.ones((1,) + succ.shape[1:], succ.dtype))
        classes = pad_axis0(classes, pad_to, 0)
        prob, reward, upper0 = (pad_axis0(t, pad_to, 0.0) for t in (prob, reward, upper0))
        terminal = pad_axis0(terminal, pad_to, True)
    cast = lambda a: jnp.asarray(a, dtype)
    return _GridArrays(jnp.asarray(succ), jnp.asarray(classes), grid.index, cast(grid.weight), cast(prob), cast(reward),
                       jnp.asarray(terminal), cast(upper0), cast(m.discount))


# --- the public entry point --------------------------------------------------------------


def solve(
    momdp: MOMDP,
    resolution: int = 10,
    *,
    method: str = "auto",
    cap: Optional[int] = None,
    tol: float = 1e-6,
    gap_tol: float = 5e-4,
    max_sweeps: int = 5000,
    dtype=jnp.float32,
    progress: bool = True,
    progress_every: int = 10,
    max_dims: int = 2,
    memory_budget: int = 2**30,
    chunks: Optional[int] = None,
    devices=None,
    lower_bound: bool = True,
    time_limit: Optional[float] = None,
    memory_limit: int = 8 * 2**30,
    seed: int = 0,
) -> Solution:
    """Solve a MOMDP's belief MDP by jitted value iteration, with certified bounds.

    Args:
      momdp: the model.
      resolution: M, the Freudenthal grid's resolution (``"grid"``).
      method: ``"lattice"``, ``"grid"``, ``"point"`` or ``"auto"`` (the lattice when the hidden
        value is static and there are at most ``max_dims`` distinct informative likelihood
        vectors; else the grid when ``resolution >= 4`` and it fits ``memory_limit``; else point).
      cap: largest count per lattice axis (default: `default_cap` of the discount, grown by
        half while the cap rather than the sweeps keeps the gap above ``gap_tol``, up to 64).
      tol: stop when the Bellman residual (sup norm) is below this.
      gap_tol: (lattice, point) stop when ``(upper - lower) / |lower|`` at the initial belief is below this.
      max_sweeps: static cap on the sweeps.
      dtype: ``jnp.float32`` (default) or ``jnp.float64`` (runs with x64 enabled).
      progress: print the residual and bounds to stderr every ``progress_every`` sweeps.
      max_dims: largest lattice dimension ``"auto"`` accepts.
      memory_budget: bytes one block of a sweep's intermediate may take; the sweep is cut
        into blocks of observed states to fit (`coadapt.planning.scale`).
      chunks: force this many blocks (overrides ``memory_budget``).
      devices: shard the tables over these devices along the observed-state axis
        (``"all"`` for every device; ``None``: one device).
      lower_bound: (grid) also compute a certified lower bound of ``V*`` by point-based
        alpha-vector backups (`coadapt.planning.alpha`), when one sweep of them fits four
        memory budgets (else the lower bound is NaN).
      time_limit: (point) seconds after which the bounds reached are returned (default 60).
      memory_limit: bytes the tables of a method may take; above it the method is refused
        (by name) or passed over (``"auto"``).
      seed: (point) the seed of the belief sampling.

    Returns:
      A `Solution`.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.planning.builders import bam_momdp
      >>> sol = solve(bam_momdp(table_carrying()), progress=False)
      >>> sol.method, sol.gap < 1e-3, sol.upper_bound >= sol.lower_bound
      ('lattice', True, True)
    """
    opts = dict(method=method, cap=cap, tol=tol, gap_tol=gap_tol, max_sweeps=max_sweeps, dtype=dtype, progress=progress,
                progress_every=progress_every, max_dims=max_dims, memory_budget=memory_budget, chunks=chunks, devices=devices,
                lower_bound=lower_bound, time_limit=time_limit, memory_limit=memory_limit, seed=seed)
    if method not in METHODS:
        raise ValueError(f"solve: unknown method {method!r} (expected one of: {', '.join(METHODS)})")
    if np.dtype(dtype) == np.float64 and not jax.config.jax_enable_x64:
        with jax.enable_x64(True):
            return solve(momdp, resolution, **opts)
    start = time.perf_counter()
    if method == "point":
        return _point_solution(momdp, dtype, progress, time_limit, gap_tol, memory_limit, seed, start)
    every = progress_every if progress else 0
    cast = lambda a: jnp.asarray(a, dtype)
    m = arrays_only(momdp)._replace(branch_prob=cast(momdp.branch_prob), observation=cast(momdp.observation), reward=cast(momdp.reward),
                       discount=cast(momdp.discount), initial_belief=cast(momdp.initial_belief),
                       hidden_transition=None if momdp.hidden_transition is None else cast(momdp.hidden_transition))
    x0, num_x = int(m.initial_state), m.num_states
    mesh = None if devices is None else state_mesh(None if devices == "all" else devices)
    ndev = 1 if mesh is None else mesh.devices.size
    item = np.dtype(dtype).itemsize
    per_x = m.num_actions * m.num_branches * m.num_observations
    lat = None
    if method in ("auto", "lattice"):
        lat = find_lattice(m, default_cap(float(m.discount)) if cap is None else cap, max_dims=max_dims if method == "auto" else 8)
        if lat is None and method == "lattice":
            raise ValueError("solve(method='lattice'): the MOMDP has no count lattice (moving hidden value or too many likelihood classes)")
    if lat is None:
        est = grid_estimate(momdp, resolution, item)
        fits = est["bytes"] <= memory_limit
        if method == "auto" and (resolution < 4 or not fits):
            if progress:
                why = f"resolution {resolution} < 4" if resolution < 4 else f"needs {_size(est['bytes'])} > {_size(memory_limit)}"
                print(f"[coadapt solve] no lattice; a grid on {m.num_hidden} hidden values {why}: point-based instead",
                      file=sys.stderr, flush=True)
            return _point_solution(momdp, dtype, progress, time_limit, gap_tol, memory_limit, seed, start)
        if not fits:
            raise ValueError(f"solve(method='grid'): a resolution-{resolution} grid on {m.num_hidden} hidden values has "
                             f"{est['points']:,} points x {num_x} observed states and needs about {_size(est['bytes'])} "
                             f"(memory limit {_size(memory_limit)}); use method='point' (point-based value iteration) "
                             f"or a smaller resolution")
        if progress:
            print(f"[coadapt solve] grid estimate: {est['points']:,} belief points x {num_x} observed states, "
                  f"about {_size(est['bytes'])}, {est['flops']:.2e} multiply-adds per sweep", file=sys.stderr, flush=True)
    mdp = mdp_values(m, tol=1e-6 if np.dtype(dtype) == np.float32 else 1e-10, max_sweeps=max_sweeps)
    sigma = jnp.argmax(mdp.q, axis=1).T  # [Y, X] the known-y optimal policies: belief-independent, so executable
    if lat is not None:
        sigma_values = policy_values(m, sigma, tol=1e-6 if np.dtype(dtype) == np.float32 else 1e-10, max_sweeps=max_sweeps)
        while True:
            # a block's intermediates: the gathered successor rows of both tables, unfused at worst
            n_chunks = min(num_x, chunks or num_chunks(2 * 2 * num_x * per_x * lat.counts.shape[0] * item // ndev, memory_budget))
            arr = lattice_tables(m, lat, mdp.v, sigma_values, dtype, num_states=padded_size(num_x + 1, n_chunks * ndev))
            if mesh is not None:
                arr = shard_states(arr, mesh, {f: 0 for f in arr.per_state_fields})
            up, low, q, res, sweeps = lattice_value_iteration(arr, x0, cast(tol), cast(gap_tol), max_sweeps=max_sweeps,
                                                              progress_every=every, chunks=n_chunks)
            ub, lb = float(up[x0, 0]), float(low[x0, 0])
            # the default cap grows while the cap, not the sweeps, holds the gap above gap_tol
            cap_bound = (ub - lb) > gap_tol * abs(lb) and int(sweeps) < max_sweeps
            if cap is not None or not cap_bound or lat.cap >= _MAX_CAP:
                break
            if progress:
                print(f"[coadapt solve/lattice] gap {(ub - lb) / max(abs(lb), 1e-12):.2e} held by cap {lat.cap}: "
                      f"refining to {min(_MAX_CAP, int(np.ceil(lat.cap * 1.5)))}", file=sys.stderr, flush=True)
            lat = find_lattice(m, min(_MAX_CAP, int(np.ceil(lat.cap * 1.5))), max_dims=lat.num_dims)
        return Solution("lattice", up[:num_x], low[:num_x], q[:num_x], lb, ub, lb, float(res), int(sweeps),
                        time.perf_counter() - start, lat, sigma.astype(jnp.int32), sigma_values)
    bgrid = belief_grid(m, resolution, dtype)
    g = bgrid.points.shape[0]
    num_c = bgrid.index.shape[0]
    # two-stage interpolation when the [C, X, G] table of interpolated values fits a few budgets
    two_stage = num_c * num_x * g * item <= 4 * memory_budget
    if two_stage:
        need = max(2 * num_c * g * m.num_hidden * num_x * item, 3 * num_x * per_x * g * item)
    else:
        need = 4 * num_x * per_x * g * m.num_hidden * 4
    n_chunks = min(num_x, chunks or num_chunks(need // ndev, memory_budget))
    arr = _grid_arrays(m, bgrid, mdp.v, dtype, pad_to=padded_size(num_x, n_chunks * ndev))
    if mesh is not None:
        arr = shard_states(arr, mesh, {f: 0 for f in ("succ", "classes", "prob", "reward", "terminal", "upper0")})
    i0, w0 = grid_mod.interpolate(cast(m.initial_belief), resolution)
    v, q, res, sweeps = _grid_vi(arr, x0, w0, i0, cast(tol), max_sweeps=max_sweeps, progress_every=every, chunks=n_chunks,
                                 two_stage=two_stage)
    value = float((w0 * v[x0, i0]).sum())
    lower = float("nan")
    if lower_bound and work_per_sweep(m, g, num_c) * 8 <= 4 * memory_budget:
        # as many sweeps as the upper iteration needed: both converge at the rate gamma
        lower = grid_lower_bound(m, bgrid, _transition_matrices(m), sigma, max_sweeps=max(int(sweeps), 1)).value
    return Solution("grid", v[:num_x], None, q[:num_x], value, value, lower, float(res), int(sweeps),
                    time.perf_counter() - start, bgrid)


_MAX_CAP = 64
METHODS = ("auto", "lattice", "grid", "point")


def _size(num_bytes: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if num_bytes >= scale:
            return f"{num_bytes / scale:.1f} {unit}"
    return f"{int(num_bytes)} B"


def grid_estimate(m: MOMDP, resolution: int, itemsize: int = 4) -> dict:
    """A grid solve's size before it is built: ``{"points", "bytes", "flops"}`` (flops per sweep).

    Counts the interpolation tables (``C G Y`` indices and weights, ``C <= X A K O`` successor
    classes) and the sweep's tables (``X A K O G``), from the sizes alone.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> grid_estimate(tiger_momdp(), 10)["points"]
      11
    """
    y = m.num_hidden
    g = grid_mod.num_grid_points(y, resolution)
    per_x = m.num_actions * m.num_branches * m.num_observations
    classes = m.num_states * per_x
    return {"points": g, "bytes": int(classes * g * y * (4 + itemsize) + 4 * m.num_states * per_x * g * itemsize),
            "flops": float(m.num_states * per_x * g * y)}


def _point_solution(momdp: MOMDP, dtype, progress: bool, time_limit, gap_tol: float, memory_limit: int, seed: int,
                    start: float) -> Solution:
    """`solve` by point-based value iteration: refused at once when its sets cannot fit ``memory_limit``."""
    from coadapt.planning.factoring import point_based_flat, prepare_flat
    from coadapt.planning.point_based import estimate, point_based

    flat = prepare_flat(momdp, dtype) if momdp.num_states == 1 and momdp.num_branches == 1 else None
    target = momdp if flat is None else flat.factored.momdp
    if flat is not None and progress:
        print(f"[coadapt solve] the observations keep part of the state known: {target.num_states} observed classes of at "
              f"most {target.num_hidden} of the {momdp.num_hidden} states; solving over them "
              f"(coadapt.planning.factoring)", file=sys.stderr, flush=True)
    est = estimate(target, itemsize=np.dtype(dtype).itemsize)
    if est["bytes"] > memory_limit:
        raise ValueError(f"solve(method='point'): {target.num_states} observed states x {target.num_hidden} hidden values "
                         f"need about {_size(est['bytes'])} for the smallest sets (memory limit {_size(memory_limit)}); "
                         f"factor the model (observed parts as observed states) or raise memory_limit")
    if progress:
        print(f"[coadapt solve] point-based estimate: {target.num_states} observed states x {target.num_hidden} hidden values, "
              f"{est['points']} beliefs backed up per round, about {_size(est['bytes'])} at the start, "
              f"{est['flops']:.2e} multiply-adds per round; time limit {60.0 if time_limit is None else time_limit:g} s",
              file=sys.stderr, flush=True)
    options = dict(time_limit=60.0 if time_limit is None else time_limit, gap_tol=gap_tol, dtype=dtype, seed=seed,
                   progress=progress)
    r = point_based(momdp, **options) if flat is None else point_based_flat(flat, **options)
    b = r.bounds
    return Solution("point", b.upper.values, None, jnp.moveaxis(b.upper.q, 1, 2), r.lower_bound, r.upper_bound, r.lower_bound,
                    r.upper_bound - r.lower_bound, b.rounds, time.perf_counter() - start, b)


def default_cap(discount: float) -> int:
    """Lattice cap from the discount: 16 at ``gamma = 0.95``, growing as ``(1 - gamma) ** -0.5``.

    Measured on table carrying: cap 16 gives a certified gap of 0.03% at ``gamma = 0.95``
    (11 angles), cap 28 gives 0.03% at ``gamma = 0.983`` (43 angles).
    """
    return int(np.clip(np.ceil(16.0 * np.sqrt(0.05 / max(1.0 - discount, 1e-6))), 12, 64))
