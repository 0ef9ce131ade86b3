"""Benchmark point-based value iteration (`coadapt.planning.point_based`); every figure is measured in this one run.

For each builder's problem (Tiger, Tag, Tag flattened with the robot's start unknown as in
SARSOP's ``TagAvoid.pomdp``, solved through its observed classes, RockSample(7, 8)) it runs
`point_based` for a time
limit and prints the certified bounds at the start belief, the time at which the lower bound
first came within 1% of SARSOP's published value, the final gap, and (Tiger) the grid
solver's bounds beside them. Then the backup kernel: one jitted, vmapped batch of point-based
backups of both bounds at the beliefs Tag's run stored, against a plain NumPy backup of the
same beliefs with the same sets in this process (`numpy_backup`: loops over actions,
branches and observations, matrix products inside), and the ratio per belief.

References (SARSOP's lower bounds after 60 s, as measured for issue 11): Tag -5.959,
RockSample(7, 8) 21.125; Tiger's optimum 19.3713 at the uniform belief. Our Tag starts the
robot at a uniform cell it knows (`tag_start_weights`), the published one at a cell it learns
after one step, so the two optima need not be equal.

Run: ``python benchmarks/bench_point_based.py [--seconds S] [--only tag,rocksample,...]``;
about 3 x S seconds plus compilation on two cores (S = 60 by default).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning import solve, tiger_momdp
from coadapt.planning.bounds import point_tables
from coadapt.planning.classic import rocksample_momdp, tag_momdp, tag_start_weights
from coadapt.planning.factoring import point_based_flat, prepare_flat
from coadapt.planning.formats.joint import flatten_momdp
from coadapt.planning.mdp import arrays_only
from coadapt.planning.point_based import backup, point_based

REFERENCE = {"tiger": 19.3713, "tag": -5.959, "rocksample(7,8)": 21.125}


def numpy_backup(m, lower, upper, x, b):
    """One point-based backup of both bounds at ``(x, b)`` in plain NumPy (dense tables)."""
    g = float(m.discount)
    bp, obs, rew = (np.asarray(v, np.float64) for v in (m.branch_prob, m.observation, m.reward))
    trans = np.asarray(m.hidden_transition, np.float64)
    succ = np.asarray(m.successor)
    vec, cnt = np.asarray(lower.vectors, np.float64), np.asarray(lower.count)
    q, corner = np.asarray(upper.q, np.float64), np.asarray(upper.corner, np.float64)
    ub_b, ub_v, ub_n = np.asarray(upper.beliefs, np.float64), np.asarray(upper.values, np.float64), np.asarray(upper.count)
    best_alpha, best_val, best_up = None, -np.inf, -np.inf
    for a in range(m.num_actions):
        alpha = rew[x, a].copy()
        up = float(rew[x, a] @ b)
        for k in range(m.num_branches):
            nx = succ[x, a, k]
            moved = (b * bp[x, a, k]) @ trans[x, a, k]
            for o in range(m.num_observations):
                beta = moved * obs[nx, a, :, o]
                p = beta.sum()
                if p <= 0:
                    continue
                al = vec[nx, :cnt[nx]]
                pick = al[np.argmax(al @ beta)]
                alpha += g * bp[x, a, k] * (trans[x, a, k] @ (obs[nx, a, :, o] * pick))
                bel, val = ub_b[nx, :ub_n[nx]], ub_v[nx, :ub_n[nx]]
                saw = beta @ corner[nx]
                if len(val):
                    with np.errstate(divide="ignore", invalid="ignore"):
                        ratio = np.where(bel > 0, beta / np.where(bel > 0, bel, 1), np.inf).min(axis=1)
                    saw = min(saw, saw + float(np.min(ratio * (val - bel @ corner[nx]))))
                up += g * min(float((q[nx] @ beta).max()), saw)
        if alpha @ b > best_val:
            best_alpha, best_val = alpha, float(alpha @ b)
        best_up = max(best_up, up)
    return best_alpha, best_val, best_up


def run(name, m, seconds, flat=False, **kw):
    if flat:
        r = point_based_flat(prepare_flat(m), time_limit=seconds, gap_tol=1e-4, progress=False, **kw)
    else:
        r = point_based(m, time_limit=seconds, gap_tol=1e-4, progress=False, **kw)
    hist = r.bounds.history
    ref = REFERENCE[name.split(" ")[0]]
    hit = np.nonzero(hist[:, 1] >= ref - 0.01 * abs(ref))[0]
    within = f"{hist[hit[0], 0]:.1f} s" if len(hit) else "not reached"
    gap = (r.upper_bound - r.lower_bound) / abs(r.lower_bound)
    print(f"{name:16s} lower {r.lower_bound:9.4f}  upper {r.upper_bound:9.4f}  gap {gap:8.2%}  reference {ref:8.4f}  "
          f"(lower / reference {r.lower_bound / ref:.4f})  within 1% at {within}  rounds {r.bounds.rounds}  "
          f"{r.seconds:.1f} s", flush=True)
    return r


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--only", default="tiger,tag,tag-flat,rocksample")
    args = ap.parse_args()
    only = args.only.split(",")
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; time limit {args.seconds:g} s per problem")
    if "tiger" in only:
        run("tiger", tiger_momdp(), min(args.seconds, 30.0), slots=512)
        grid = solve(tiger_momdp(), resolution=200, method="grid", progress=False)
        print(f"{'tiger (grid)':16s} lower {grid.lower_bound:9.4f}  upper {grid.upper_bound:9.4f}  {grid.seconds:.1f} s")
    tag = None
    if "tag" in only:
        tag = run("tag", tag_momdp(), args.seconds, start_weights=tag_start_weights(), trajectories=32, depth=40,
                  max_upper=256, slots=256)
    if "tag-flat" in only:  # SARSOP's TagAvoid.pomdp as it is: flat, the robot's start cell learnt after one step
        flat = flatten_momdp(tag_momdp())
        b0 = np.zeros(flat.num_hidden)
        b0[:29 * 29] = 1.0 / (29 * 29)
        run("tag (flat)", flat._replace(initial_belief=b0), args.seconds, flat=True)
    if "rocksample" in only:
        run("rocksample(7,8)", rocksample_momdp(7, 8), args.seconds, trajectories=16, depth=40, max_upper=128, slots=64)
    if tag is not None:
        m = arrays_only(tag_momdp())
        t = point_tables(m)
        lower, upper = tag.bounds.lower, tag.bounds.upper
        used = np.arange(upper.beliefs.shape[1])[None, :] < np.asarray(upper.count)[:, None]
        xs, slots = np.nonzero(used)
        order = np.random.default_rng(0).permutation(len(xs))[:512]
        xs, beliefs = xs[order], np.asarray(upper.beliefs)[xs[order], slots[order]]
        batch = jax.jit(jax.vmap(lambda x, b: backup(t, lower, upper, x, b)))
        jax.block_until_ready(batch(jnp.asarray(xs), jnp.asarray(beliefs)))
        start = time.perf_counter()
        out = jax.block_until_ready(batch(jnp.asarray(xs), jnp.asarray(beliefs)))
        jax_s = (time.perf_counter() - start) / len(xs)
        ref = [numpy_backup(m, lower, upper, int(x), np.asarray(b, np.float64)) for x, b in zip(xs[:32], beliefs[:32])]
        start = time.perf_counter()
        ref = [numpy_backup(m, lower, upper, int(x), np.asarray(b, np.float64)) for x, b in zip(xs[:32], beliefs[:32])]
        np_s = (time.perf_counter() - start) / 32
        err_lo = max(abs(float(out[2][i]) - ref[i][1]) for i in range(32))
        err_up = max(abs(float(out[3][i]) - ref[i][2]) for i in range(32))
        print(f"backup of both bounds at Tag's stored beliefs ({int(np.asarray(lower.count).sum())} alphas, "
              f"{int(np.asarray(upper.count).sum())} upper points): jitted batch of {len(xs)} {jax_s * 1e6:.0f} us per belief, "
              f"NumPy {np_s * 1e6:.0f} us per belief: ratio {np_s / jax_s:.1f}x; largest difference lower {err_lo:.1e}, "
              f"upper {err_up:.1e}")


if __name__ == "__main__":
    main()
