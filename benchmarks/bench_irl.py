"""Benchmark inverse RL on place-and-drill; every figure is measured in this one run.

Prints, for the two type MDPs of place-and-drill (109 decision states, 4 robot actions,
4 features; the human model counted from 18 simulated participants per type, 3
demonstrations each, 5% deviations):

* soft value iteration, jitted (`coadapt.models.irl.soft_value_iteration`, second call:
  compiled), against a plain NumPy implementation of the same iteration in this process
  (the same dense tables, the same stopping rule), float64 and float32, with the ratios;
* a full fit: `maxent_irl` (L-BFGS, l2 = 0.01) and `projection_irl` (the thesis's method),
  first call (with compilation, on the first type only) and later calls, also in units of
  one NumPy soft VI (the reward for the soft-VI timing: ``w = (-1, 0, -5 [safe], 0)``);
* the same soft-VI comparison on a random dense MDP with 1,000 states, 8 actions, 8 features.

Run: ``python benchmarks/bench_irl.py`` (CPU unless ``JAX_PLATFORMS`` says otherwise).
"""

from __future__ import annotations

import time
import warnings

import jax
import numpy as np

from coadapt.models import drill_rewards as dr
from coadapt.models import irl
from coadapt.tasks import place_and_drill, simulate_demonstrations
from coadapt.tasks.decisions import decision_steps, decisions


def numpy_soft_vi(transition, features, discount, valid, terminal, w, tol=1e-6, max_iterations=10_000):
    """Soft value iteration in plain NumPy: ``V = logsumexp_valid(R + gamma P V)``, 0 in terminal states.

    Stops as `coadapt.models.irl.soft_value_iteration` does: sup-norm change ``<= tol * max(1, |V|)``.
    """
    reward = features @ w  # [S, A]
    usable = valid | terminal[:, None]
    v = np.zeros(transition.shape[0], transition.dtype)
    flat = transition.reshape(-1, transition.shape[2])
    for i in range(1, max_iterations + 1):
        q = reward + discount * (flat @ v).reshape(reward.shape)
        q = np.where(terminal[:, None], 0.0, q)
        m = np.where(usable, q, -np.inf).max(axis=1)
        lse = m + np.log(np.where(usable, np.exp(q - m[:, None]), 0.0).sum(axis=1))
        v_new = np.where(terminal, 0.0, lse).astype(v.dtype)
        change = np.abs(v_new - v).max()
        v = v_new
        if change <= tol * max(1.0, np.abs(v).max()):
            return v, i
    return v, max_iterations


def timed(fn, repeat=20):
    """Median seconds of ``fn()`` over ``repeat`` calls (results blocked on)."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def compare_soft_vi(name, mdp, w):
    """Print jitted vs NumPy soft VI on one MDP; return the NumPy float64 time."""
    checked = irl.check_mdp(mdp)
    out = irl.soft_value_iteration(checked, w)  # compile
    sweeps = int(out.iterations)
    t_jax = timed(lambda: irl.soft_value_iteration(checked, w).v)
    rows = [f"{name}: soft VI to 1e-6 ({sweeps} sweeps), jitted float32 {t_jax * 1e3:.3f} ms"]
    t64 = None
    for dtype in (np.float64, np.float32):
        args = (np.asarray(mdp.transition, dtype), np.asarray(mdp.features, dtype), dtype(mdp.discount),
                np.asarray(mdp.valid), np.asarray(mdp.terminal), np.asarray(w, dtype))
        v_np, n_np = numpy_soft_vi(*args)
        t_np = timed(lambda: numpy_soft_vi(*args), repeat=5)
        t64 = t_np if dtype is np.float64 else t64
        err = float(np.abs(v_np - np.asarray(out.v)).max())
        rows.append(f"   NumPy {np.dtype(dtype).name} {t_np * 1e3:.3f} ms ({n_np} sweeps, |V - V_jax| = {err:.1e}): "
                    f"jitted is {t_np / t_jax:.1f}x faster")
    print("\n".join(rows))
    return t64


def main():
    task = place_and_drill()
    logs, truth = simulate_demonstrations(task, np.repeat([0, 1], 18), jax.random.PRNGKey(0), 3, deviation=0.05)
    warnings.simplefilter("ignore")  # the fits are timed, not judged, here
    d = decisions(task)
    z, r, h_next, mask = decision_steps(d, logs)
    rows_of = truth.type[np.asarray(logs.participant)]
    print(f"JAX {jax.__version__} on {jax.devices()[0].platform}; place-and-drill: 18 participants x 3 per type")
    for k, name in enumerate(("efficient", "safe")):
        rows = rows_of == k
        mdp = irl.check_mdp(dr.type_mdp(d, dr.human_probs_from_counts(d, z[rows], r[rows], h_next[rows], mask[rows])))
        traj = irl.Trajectories(z[rows], r[rows], mask[rows])
        t_np = compare_soft_vi(f"{name} MDP ({mdp.num_states} states)", mdp, np.array([-1.0, 0.0, -5.0 * k, 0.0]))
        for label, fit in (("maxent_irl (L-BFGS, l2=0.01)", lambda: irl.maxent_irl(mdp, traj, l2=0.01)),
                           ("projection_irl (exact hull)", lambda: irl.projection_irl(mdp, traj, jax.random.PRNGKey(2)))):
            t = time.perf_counter()
            out = jax.block_until_ready(fit())
            first = time.perf_counter() - t
            second = timed(fit, repeat=5)
            its = int(out.iterations)
            print(f"   {label}: {its} iterations, first call {first:.2f} s, then {second * 1e3:.1f} ms "
                  f"= {second / t_np:.1f} NumPy soft VIs")
    rng = np.random.default_rng(0)
    num_s, num_a, num_f = 1000, 8, 8
    transition = rng.dirichlet(np.full(num_s, 0.05), size=(num_s, num_a)).astype(np.float32)
    terminal = np.zeros(num_s, bool)
    terminal[-10:] = True
    big = irl.FiniteMDP(transition, rng.normal(size=(num_s, num_a, num_f)).astype(np.float32), 0.95,
                        np.full(num_s, 1.0 / num_s, np.float32), terminal, np.ones((num_s, num_a), bool))
    compare_soft_vi(f"random MDP ({num_s} states, {num_a} actions)", big, rng.normal(size=num_f).astype(np.float32) * 0.1)


if __name__ == "__main__":
    main()
