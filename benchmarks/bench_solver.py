"""Benchmark the MOMDP solver; every figure is measured in this one run.

Prints, for the default table-carrying MOMDP (k = 3, 5 alphas, eps = 0.05) and the
long-horizon variant (43 angles, start 19, gamma = 0.95 ** (1/3)):

* the whole solve time including compilation (first call in this process) and the
  certified gap it reaches (targets: < 2 s and < 20 s to a 0.1% gap);
* the time per sweep of the jitted lattice sweep and of two plain NumPy implementations of
  the same sweep, with the ratios (target >= 20x): `numpy_sweep_shifted`, the reference
  kept from the solver's first version (shifted copies of the value table, then a row
  gather), and `numpy_sweep`, which borrows the jitted kernel's slice gathers and is the
  fastest NumPy form measured (it runs close to copy bandwidth itself on small models);
* the bytes one sweep must move (read the probability and reward tables and both value
  tables, write both value tables) against the copy bandwidth of a large NumPy copy;
* the latency of the jitted robot step (belief update, next state, next action).

Run: ``python benchmarks/bench_solver.py`` (CPU; ``JAX_PLATFORMS`` as you like). With
``--scale`` it also runs two sweeps of the grid solver on a synthetic MOMDP with 100,000
observed states and 1,001 grid points, in memory-bounded blocks, and prints the peak memory.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning import bam_momdp, evaluate_exact, make_step, solution_policy, solve
from coadapt.planning.lattice import find_lattice
from coadapt.planning.mdp import arrays_only, mdp_values, policy_values
from coadapt.planning.grid import interpolate
from coadapt.planning.lattice_vi import lattice_tables, lattice_value_iteration
from coadapt.planning.solve import _grid_arrays, _grid_vi, belief_grid
from coadapt.tasks import table_carrying


def numpy_sweep(v, start, prob, reward, fixed, discount):
    """The lattice sweep in plain NumPy (reference): the same algorithm and tables as `lattice_value_iteration`.

    ``v [2, X, N]`` (upper, lower) -> the next ``[2, X, N]``. Each (state, action, branch)
    reads the ``N`` contiguous successor values at its flat offset; a sliding-window view
    makes that one row gather (``np.take`` of whole rows), the fastest NumPy form measured.
    """
    h, x, n = v.shape
    windows = np.lib.stride_tricks.sliding_window_view(v.reshape(-1), n)  # windows[i] = flat[i : i + n]
    base = (np.arange(h) * x * n)[:, None, None, None]
    rows = windows[base + start[None]]  # [2, X, A, B, N]
    pa = prob[None]  # [1, X, A|1, B-1, N]
    expect = rows[..., -1, :] + (pa * (rows[..., :-1, :] - rows[..., -1:, :])).sum(axis=3)
    best = (reward[None] + discount * expect).max(axis=2)  # [2, X, N]
    clamped = np.stack([np.minimum(best[0], v[0]), np.maximum(best[1], v[1])])
    return np.where(fixed[None], v, clamped)


def numpy_sweep_shifted(v, prob_all, reward, gidx, shift, fixed, discount):
    """The first NumPy reference (kept from the solver's first version): shifted copies, then a row gather.

    ``shift [D + 1, N]`` the node after a step of each class, ``gidx [X, A, K, O]`` the row
    ``successor * (D + 1) + class`` of the shifted copies, ``prob_all [X, A|1, K, O, N]``.
    """
    h, x, n = v.shape
    vs = v[:, :, shift].reshape(h, x * shift.shape[0], n)  # shifted copies per class
    nxt = vs[:, gidx]  # [2, X, A, K, O, N]
    best = (reward[None] + discount * (prob_all[None] * nxt).sum(axis=(3, 4))).max(axis=2)
    clamped = np.stack([np.minimum(best[0], v[0]), np.maximum(best[1], v[1])])
    return np.where(fixed[None], v, clamped)


def numpy_grid_sweep(v, succ, classes, index, weight, prob, reward, terminal, discount):
    """The Freudenthal-grid sweep in plain NumPy (reference): the same two-stage algorithm as `_grid_backup`."""
    x, g = v.shape
    interp = (weight[..., None] * v.T[index]).sum(axis=2)  # [C, G, X] every state at every class's successors
    table = np.moveaxis(interp, 2, 1).reshape(-1, g)  # [C X, G]
    nxt = table[classes * x + succ[..., None]]  # [X, A, K, O, G]
    q = reward + discount * (prob * nxt).sum(axis=(2, 3))  # [X, A, G]
    return np.where(terminal[:, None], 0.0, np.minimum(q.max(axis=1), v))


def grid_sweep_figures(m, resolution, sweeps: int = 10):
    """Per-sweep seconds of the jitted and the NumPy grid sweep, and the bytes a sweep moves."""
    mm = arrays_only(m)
    mdp = mdp_values(mm)
    bg = belief_grid(mm, resolution)
    arr = _grid_arrays(mm, bg, mdp.v, jnp.float32)
    i0, w0 = interpolate(mm.initial_belief, resolution)
    never = jnp.asarray(-1.0, jnp.float32)
    run = lambda n: jax.block_until_ready(_grid_vi(arr, 0, w0, i0, never, max_sweeps=n, progress_every=0, two_stage=True))
    run(sweeps), run(2 * sweeps)
    jax_per_sweep = (min(_timed(lambda: run(2 * sweeps)) for _ in range(7)) - min(_timed(lambda: run(sweeps)) for _ in range(7))) / sweeps
    a = {k: np.asarray(v) for k, v in arr._asdict().items()}
    args = (a["succ"], a["classes"], a["index"], a["weight"], a["prob"], a["reward"], a["terminal"], float(a["discount"]))
    numpy_grid_sweep(a["upper0"], *args)
    np_per_sweep = min(_timed(lambda: numpy_grid_sweep(a["upper0"], *args)) for _ in range(7))
    moved = a["prob"].nbytes + a["reward"].nbytes + 2 * a["upper0"].nbytes + a["classes"].nbytes
    return jax_per_sweep, np_per_sweep, moved, a["upper0"].shape[1]


def copy_bandwidth(num_bytes: int = 512 * 2**20, repeats: int = 5) -> float:
    """Bytes per second moved (read + write) by ``np.copyto`` of a large array."""
    src = np.ones(num_bytes // 4, np.float32)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    best = min(_timed(lambda: np.copyto(dst, src)) for _ in range(repeats))
    return 2 * src.nbytes / best


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def sweep_figures(m, cap, sweeps: int = 40):
    """Per-sweep seconds of the jitted and the NumPy lattice sweeps, and the bytes a sweep moves."""
    mm = arrays_only(m)
    mdp = mdp_values(mm)
    sigma = jnp.argmax(mdp.q, axis=1).T
    lat = find_lattice(mm, cap)
    arr = lattice_tables(mm, lat, mdp.v, policy_values(mm, sigma), jnp.float32)
    x0 = int(mm.initial_state)
    never = jnp.asarray(-1.0, jnp.float32)
    run = lambda n: jax.block_until_ready(lattice_value_iteration(arr, x0, never, never, max_sweeps=n))
    run(sweeps), run(2 * sweeps)  # compile both
    jax_per_sweep = (min(_timed(lambda: run(2 * sweeps)) for _ in range(7)) - min(_timed(lambda: run(sweeps)) for _ in range(7))) / sweeps
    a = {k: np.asarray(v) for k, v in arr._asdict().items()}
    a["prob"] = a["lik"] @ a["beliefs"]  # [X, A|1, B-1, N] the belief-weighted tables, precomputed for NumPy
    a["reward"] = a["reward"] @ a["beliefs"]  # [X, A, N]
    v = np.stack([np.where(a["fixed"], a["fixed_upper"], a["upper0"]), a["fixed_lower"]])
    discount = float(a["discount"])
    reps = 7 if v.size < 2_000_000 else 3
    nxt = numpy_sweep(v, a["start"], a["prob"], a["reward"], a["fixed"], discount)
    np_per_sweep = min(_timed(lambda: numpy_sweep(v, a["start"], a["prob"], a["reward"], a["fixed"], discount)) for _ in range(reps))
    jax_next = np.stack([np.asarray(t) for t in lattice_value_iteration(arr, x0, never, never, max_sweeps=1)[:2]])
    assert np.allclose(nxt, jax_next, rtol=1e-5, atol=1e-5), "the NumPy reference and the jitted sweep disagree"
    x, num_a, k, o = np.asarray(lat.classes).shape
    d1 = lat.num_dims + 1
    gidx = np.asarray(mm.successor)[:, :, :, None] * d1 + np.asarray(lat.classes)
    pad = np.broadcast_to(np.arange(x, v.shape[1])[:, None, None, None] * d1, (v.shape[1] - x, num_a, k, o))
    gidx = np.concatenate([gidx, pad])  # the padding states stay put
    prob_all = np.concatenate([a["prob"], 1.0 - a["prob"].sum(axis=2, keepdims=True)], axis=2)
    prob_all = prob_all.reshape(prob_all.shape[:2] + (k, o, -1))
    args = (prob_all, a["reward"], gidx, np.asarray(lat.shift), a["fixed"], discount)
    assert np.allclose(numpy_sweep_shifted(v, *args), nxt, rtol=1e-5, atol=1e-5)
    first_per_sweep = min(_timed(lambda: numpy_sweep_shifted(v, *args)) for _ in range(reps))
    moved = a["prob"].nbytes + a["reward"].nbytes + a["fixed"].nbytes + 2 * v.nbytes  # read the tables, read/write both value tables
    return jax_per_sweep, np_per_sweep, first_per_sweep, moved, a["prob"].shape


def step_latency(m, sol, calls: int = 2000) -> float:
    """Seconds per call of the jitted control-loop step (update belief, move, act)."""
    pol = solution_policy(sol, m)
    step = make_step(pol, m)
    jax.block_until_ready(step(pol.init(), 0, 0, 1))
    state, x, a = pol.init(), 0, 0
    t0 = time.perf_counter()
    for i in range(calls):  # a closed loop: the human's action in, the next robot action out
        state, x, a = step(state, x, a, i % 2)
        a.block_until_ready()
    return (time.perf_counter() - t0) / calls


def synthetic_momdp(num_states: int, seed: int = 0):
    """A BAM-like static MOMDP with ``num_states`` observed states (for the scale run).

    Two actions, two branches, five hidden values; each state's branch probabilities are
    one of three BAM-like patterns (uninformative, "followed the robot", "kept own mode"),
    successors random, a reward of 1 on entering one of 1% absorbing states.
    """
    from coadapt.planning import MOMDP

    rng = np.random.default_rng(seed)
    alpha = np.linspace(0, 1, 5)
    lik_r = 0.95 * alpha + 0.025
    patterns = np.stack([np.full((2, 5), 0.5), np.stack([lik_r, 1 - lik_r]), np.stack([1 - lik_r, lik_r])])  # [3, K, Y]
    kind = rng.integers(0, 3, num_states)
    bp = np.broadcast_to(patterns[kind][:, None], (num_states, 2, 2, 5)).copy()
    succ = rng.integers(0, num_states, (num_states, 2, 2)).astype(np.int32)
    succ[:, :, 1] = np.where(succ[:, :, 1] == succ[:, :, 0], (succ[:, :, 0] + 1) % num_states, succ[:, :, 1])
    terminal = np.zeros(num_states, bool)
    terminal[rng.choice(num_states, num_states // 100, replace=False)] = True
    terminal[0] = False
    bp[terminal] = 0.0
    bp[terminal, :, 0] = 1.0
    succ[terminal] = np.arange(num_states)[terminal, None, None]
    reward = np.einsum("xaky,xak->xay", bp, terminal[succ].astype(float))
    reward[terminal] = 0.0
    return MOMDP(
        successor=jnp.asarray(succ), branch_prob=jnp.asarray(bp, jnp.float32),
        observation=jnp.ones((num_states, 2, 5, 1), jnp.float32), reward=jnp.asarray(reward, jnp.float32),
        terminal=jnp.asarray(terminal), discount=jnp.asarray(0.95, jnp.float32), initial_state=jnp.asarray(0, jnp.int32),
        initial_belief=jnp.full((5,), 0.2, jnp.float32),
    )


def scale_run(num_states: int = 100_000, resolution: int = 10, sweeps: int = 2, memory_budget: int = 2**30):
    """A few sweeps of the grid solver on a large synthetic MOMDP, with peak memory."""
    import resource

    m = synthetic_momdp(num_states)
    t0 = time.perf_counter()
    sol = solve(m, resolution, method="grid", progress=True, progress_every=1, tol=0.0, max_sweeps=sweeps,
                memory_budget=memory_budget)
    total = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    g = sol.upper.shape[1]
    print(f"\n== scale: X = {num_states} observed states, G = {g} grid points (Y = 5, M = {resolution}), "
          f"{sweeps} sweeps, memory budget {memory_budget / 2**30:.1f} GiB per block")
    print(f"solve incl. precompute and compilation {total:8.1f} s, upper bound at start {sol.upper_bound:.4f}")
    print(f"peak resident memory of this process   {peak / 2**30:8.2f} GiB")


def main():
    import os

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {jax.device_count()} device(s), "
          f"{os.cpu_count()} CPU(s), load average {os.getloadavg()[0]:.1f} (other jobs on the machine skew every figure)")
    bw = copy_bandwidth()
    print(f"copy bandwidth (np.copyto of 512 MiB, read + write): {bw / 1e9:.1f} GB/s")
    cases = {
        "default (11 angles, gamma 0.95)": table_carrying(),
        "long horizon (43 angles, gamma 0.983)": table_carrying(num_angles=43, start_state=19, discount=0.95 ** (1 / 3)),
    }
    for name, task in cases.items():
        t0 = time.perf_counter()
        m = bam_momdp(task, k=3)
        build = time.perf_counter() - t0
        sol = solve(m, progress=False)  # first call: includes compilation
        exact = evaluate_exact(m, sol)
        print(f"\n== {name}: X = {m.num_states} observed states, Y = {m.num_hidden}, lattice cap {sol.nodes.cap} "
              f"({sol.upper.shape[1]} nodes per state)")
        print(f"build MOMDP                 {build:8.3f} s")
        print(f"solve (incl. compilation)   {sol.seconds:8.3f} s   {sol.sweeps} sweeps, residual {sol.residual:.2e}")
        print(f"bounds at the start         lower {sol.lower_bound:.6f}  upper {sol.upper_bound:.6f}  "
              f"gap {100 * sol.gap:.4f}%   (exact policy value {exact.mean:.6f})")
        t_jax, t_np, t_idx, moved, shape = sweep_figures(m, sol.nodes.cap)
        print(f"sweep, jitted JAX           {1e3 * t_jax:8.3f} ms")
        print(f"sweep, NumPy reference      {1e3 * t_np:8.3f} ms   ratio {t_np / t_jax:6.1f}x   (same algorithm, slice gathers)")
        print(f"sweep, first NumPy reference{1e3 * t_idx:8.3f} ms   ratio {t_idx / t_jax:6.1f}x   (shifted copies + row gather)")
        print(f"bytes per sweep             {moved / 1e6:8.2f} MB  -> at copy bandwidth {1e3 * moved / bw:.3f} ms "
              f"({moved / t_jax / 1e9:.1f} GB/s achieved, {100 * moved / t_jax / bw:.0f}% of copy)")
        t_jax, t_np, moved, g = grid_sweep_figures(m, 4)
        print(f"grid sweep (M = 4, G = {g}): JAX {1e3 * t_jax:.3f} ms, NumPy {1e3 * t_np:.3f} ms, ratio {t_np / t_jax:.1f}x; "
              f"{moved / 1e6:.2f} MB of tables ({100 * moved / t_jax / bw:.0f}% of copy bandwidth)")
        print(f"robot step latency          {1e6 * step_latency(m, sol):8.1f} us")


if __name__ == "__main__":
    import sys

    main()
    if "--scale" in sys.argv:
        scale_run()
