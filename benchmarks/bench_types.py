"""Human types: mixture fit time for 18, 1,000 and 10,000 participants (NUTS, SVI) and the type-MOMDP solve.

References run in the same process:

* the papers' hard EM (K = 2, 20 restarts) on the same counts;
* the mixture's log-likelihood in plain NumPy (float64, the type summed out by
  log-sum-exp), against one evaluation of the jitted log density *and its gradient*;
* the type-MOMDP's belief-grid sweep in plain NumPy (`bench_solver.numpy_grid_sweep`),
  against the jitted sweep.

Run: ``python benchmarks/bench_types.py [--sizes 18,1000,10000]``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import jax
import numpy as np
from numpyro.infer.util import potential_energy

from bench_solver import grid_sweep_figures
from coadapt.errors import ConvergenceWarning
from coadapt.inference import fit
from coadapt.models import types_em, types_hooks, types_mixture
from coadapt.models.types_data import joint_counts
from coadapt.planning import solve
from coadapt.planning.types_momdp import type_momdp
from coadapt.tasks import decisions, expert_rewards, get_task, simulate_demonstrations


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree_util.tree_leaves(out) if not hasattr(out, "posterior") else 0)
    return time.perf_counter() - t0, out


def numpy_log_likelihood(cs, ct, w, s, t):
    """Sum over participants of log sum_k w_k p(counts_i | type k), float64."""
    ll = cs @ np.log(s).T + ct.reshape(len(ct), -1) @ np.log(t).reshape(len(t), -1).T + np.log(w)  # [P, K]
    m = ll.max(axis=1, keepdims=True)
    return float((m[:, 0] + np.log(np.exp(ll - m).sum(axis=1))).sum())


def density_figures(counts, num_types=2):
    data = types_hooks.TypesData(counts, np.ones(num_types, bool))
    z = {k: v[0] for k, v in types_mixture.initial_params(counts, num_types, 1).items()}
    grad = jax.jit(jax.value_and_grad(lambda z: potential_energy(lambda: types_hooks.model(data), (), {}, z)))
    jax.block_until_ready(grad(z))
    jax_s = min(timed(lambda: grad(z))[0] for _ in range(20))
    import numpyro.distributions as dist

    simplex = dist.biject_to(dist.constraints.simplex)
    w, s, t = (np.asarray(simplex(z[k]), np.float64) for k in ("weights", "start", "transition"))
    cs, ct = np.asarray(counts.start), np.asarray(counts.transitions)
    numpy_log_likelihood(cs, ct, w, s, t)
    np_s = min(timed(lambda: numpy_log_likelihood(cs, ct, w, s, t))[0] for _ in range(20))
    return jax_s, np_s


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", default="18,1000,10000")
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--draws", type=int, default=500)
    args = parser.parse_args()
    task = get_task("place-and-drill")
    print(f"devices: {jax.devices()}; NUTS {args.chains} chains x {args.draws} draws (+ as many warmup); SVI 2000 steps")
    print(f"{'P':>6} {'hard EM':>9} {'NUTS 1st':>9} {'NUTS 2nd':>9} {'SVI 1st':>8} {'SVI 2nd':>8} "
          f"{'2nd NUTS/EM':>11} {'grad (jax)':>11} {'ll (numpy)':>11} {'numpy/jax':>9}")
    for size in (int(v) for v in args.sizes.split(",")):
        types = ["efficient", "safe"] * (size // 2) + ["efficient"] * (size % 2)
        logs, _ = simulate_demonstrations(task, types, jax.random.PRNGKey(size), 3, deviation=0.05)
        counts = joint_counts(logs, task)
        types_em.hard_em(counts, 2)
        t_em = min(timed(lambda: types_em.hard_em(counts, 2, seed=s).assignment)[0] for s in range(3))
        kw = dict(num_types=2, progress=False, prior_draws=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            nuts = [timed(lambda s=s: fit(logs, task, "types", chains=args.chains, draws=args.draws, warmup=args.draws,
                                          seed=s, **kw))[0] for s in (0, 1)]
            svi = [timed(lambda s=s: fit(logs, task, "types", method="svi", svi_steps=2000, draws=1000, seed=s, **kw))[0]
                   for s in (0, 1)]
        g_jax, ll_np = density_figures(counts)
        print(f"{size:6d} {t_em:8.3f}s {nuts[0]:8.1f}s {nuts[1]:8.1f}s {svi[0]:7.1f}s {svi[1]:7.1f}s "
              f"{nuts[1] / t_em:11.0f} {g_jax * 1e3:9.3f}ms {ll_np * 1e3:9.3f}ms {ll_np / g_jax:9.2f}")

    d = decisions(task)
    logs, truth = simulate_demonstrations(task, ["efficient", "safe"] * 9, jax.random.PRNGKey(0), 3, deviation=0.05)
    em = types_em.hard_em(joint_counts(logs, task), 2)
    m = type_momdp(task, np.asarray(em.start), np.asarray(em.transition), expert_rewards(d), [0.5, 0.5])
    first, sol = timed(lambda: solve(m, progress=False))
    second, sol = timed(lambda: solve(m, progress=False))
    jax_sweep, np_sweep, moved, g = grid_sweep_figures(m, 4)
    print(f"type-MOMDP ({m.num_states} states, {m.num_actions} actions, {m.num_hidden} types): solve {first:.2f} s first, "
          f"{second:.3f} s second ({sol.method}, bounds [{sol.lower_bound:.3f}, {sol.upper_bound:.3f}]); "
          f"grid sweep ({g} points) {jax_sweep * 1e6:.1f} us jitted vs {np_sweep * 1e6:.1f} us NumPy: "
          f"{np_sweep / jax_sweep:.1f}x")


if __name__ == "__main__":
    main()
