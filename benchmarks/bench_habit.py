"""Benchmark: fitting the habit/optimal blend (``fit(..., model="habit")``) to 1,000 and 10,000 people.

Simulates people on `recipe` with 5 solo and 10 joint sessions each (a random robot,
eps = 0.1, eta ~ Uniform(0, 1)) and times, end to end (features, sampling, the exact
conditional eta draws, the per-participant log-likelihood, InferenceData; compilation
included; no prior group and no per-step log-likelihood, ``prior_draws=0,
step_log_likelihood=False``):

* `fit` with NUTS, one chain of ``--nuts WARMUP DRAWS`` (default 150 + 150) below
  ``--large`` people (default 10,000) and of ``--nuts-large`` (default 25 + 25) from there
  on, a modest number, to keep each size within a few minutes on two cores (one
  log-density gradient of 10,000 people costs about 0.5 s there); with bulk ESS of the
  population sites (one chain: no R-hat), divergences, the mean number of leapfrog steps
  per draw (with the gradient's cost, what a longer run would take) and the mean absolute
  error of the posterior-mean eta;
* `fit` with SVI, ``--svi STEPS DRAWS`` (default 1000 steps, 1000 draws from the guide;
  ``--svi-large`` 200 and 200: every draw costs an exact conditional eta draw and a
  per-participant log-likelihood, about 0.3 s a draw at 10,000 people);
* as a same-process reference for the cost of the model itself: one evaluation of the
  collapsed log-density (`habit_model.habit_rows`, eta_i integrated out on 128 nodes) at a
  fixed point, jitted, alone and with its gradient, against a plain NumPy evaluation of the
  same log-density (float32, checked to agree), and the ratio NumPy / JAX.

Run: ``python benchmarks/bench_habit.py [--sizes 1000 10000] [--json out.json]`` (CPU unless
``JAX_PLATFORMS`` says otherwise).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def numpy_log_density(rows, nodes, num_participants, eta_mean, eta_concentration, eps):
    """The collapsed log-density of `habit_model.habit_rows` in plain NumPy (float32, as the model).

    ``log p(mu) + log p(kappa) + log p(eps) + sum_i logsumexp_q(ll_i(u_q) + w_q(a, b))``: the
    eps-optimal row probabilities, the ``[U, Q]`` node log-likelihoods summed per participant
    (rows are sorted by participant, padding last), the Beta weights of the quadrature.
    """
    import numpy as np
    from scipy.special import betaln, logsumexp

    from coadapt.models import habit_model as hm

    f32 = np.float32
    best, valid = np.asarray(rows.optimal.best), np.asarray(rows.optimal.valid)
    action = np.asarray(rows.action)
    probs = (1 - f32(eps)) * best / best.sum(-1, keepdims=True) + f32(eps) * valid / valid.sum(-1, keepdims=True)
    opt = np.take_along_axis(probs, action[:, None], axis=-1)[:, 0]
    u = np.asarray(nodes.alpha)
    count, habit_u, person = np.asarray(rows.count), np.asarray(rows.habit), np.asarray(rows.participant)
    real = count > 0
    p = u[None, :] * habit_u[real, None] + (1 - u[None, :]) * opt[real, None]
    ll = count[real, None] * np.log(np.maximum(p, f32(hm.TINY)))
    who = person[real]
    starts = np.flatnonzero(np.r_[True, who[1:] != who[:-1]])
    per = np.zeros((num_participants, u.shape[0]), f32)
    per[who[starts]] = np.add.reduceat(ll, starts, axis=0)
    a, b = f32(eta_mean * eta_concentration), f32((1 - eta_mean) * eta_concentration)
    w = (a * np.asarray(nodes.log_a) + b * np.asarray(nodes.log_b) + np.asarray(nodes.log_c)
         - np.asarray(nodes.tail_a) * np.log(a) - np.asarray(nodes.tail_b) * np.log(b) - f32(betaln(a, b)))
    factor = logsumexp(per + w[None, :], axis=-1).sum()
    s = hm.CONCENTRATION_SCALE
    log_conc = (-np.log(eta_concentration) - np.log(s) - 0.5 * np.log(2 * np.pi)
                - 0.5 * ((np.log(eta_concentration) - hm.CONCENTRATION_LOC) / s) ** 2)
    e1, e2 = hm.EPS_PRIOR
    log_eps = (e1 - 1) * np.log(eps) + (e2 - 1) * np.log1p(-eps) - betaln(e1, e2)
    return float(factor + log_conc + log_eps)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--large", type=int, default=10000, help="from this many people on, the *-large settings")
    parser.add_argument("--nuts", type=int, nargs=2, default=[150, 150], metavar=("WARMUP", "DRAWS"))
    parser.add_argument("--nuts-large", type=int, nargs=2, default=[25, 25], metavar=("WARMUP", "DRAWS"))
    parser.add_argument("--svi", type=int, nargs=2, default=[1000, 1000], metavar=("STEPS", "DRAWS"))
    parser.add_argument("--svi-large", type=int, nargs=2, default=[200, 200], metavar=("STEPS", "DRAWS"))
    parser.add_argument("--no-svi", action="store_true")
    parser.add_argument("--repeats", type=int, default=20, help="evaluations averaged in the log-density reference")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

    import warnings

    warnings.filterwarnings("ignore", category=FutureWarning)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from numpyro.infer.util import log_density

    from coadapt.errors import ConvergenceWarning
    from coadapt.inference import diagnostics, fit
    from coadapt.models import habit, habit_hooks, habit_model as hm
    from coadapt.tasks import get_task

    warnings.filterwarnings("ignore", category=ConvergenceWarning)
    task = get_task("recipe")
    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs", file=sys.stderr)
    rows_out = []

    def record(n, method, seconds, post, truth, setting):
        d = diagnostics(post)
        pop = ("eta_mean", "eta_concentration", "eps")
        ess = min(d["ess_bulk_min"][k] for k in pop)
        err = float(np.mean(np.abs(post.posterior["eta"].mean(("chain", "draw")).values - truth)))
        steps = float(post.sample_stats["n_steps"].mean()) if method == "nuts" else float("nan")
        row = {"people": n, "method": method, "settings": setting, "seconds": round(seconds, 2),
               "ess_bulk_min_population": round(ess, 1),
               "divergences": d["divergences"], "leapfrog_steps_mean": round(steps, 2), "eta_mae": round(err, 4)}
        rows_out.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)

    reference = []
    for n in args.sizes:
        eta = np.asarray(jax.random.uniform(jax.random.PRNGKey(n), (n,)))
        t = time.perf_counter()
        study = habit.simulate_study(task, jax.random.PRNGKey(n + 1), eta, eps=0.1, solo_sessions=5, joint_sessions=10)
        sim_s = time.perf_counter() - t
        common = dict(model="habit", progress=False, seed=1, prior_draws=0, step_log_likelihood=False)
        warmup, draws = args.nuts_large if n >= args.large else args.nuts
        svi_steps, svi_draws = args.svi_large if n >= args.large else args.svi
        t = time.perf_counter()
        post = fit(study.sessions, task, chains=1, warmup=warmup, draws=draws, **common)
        record(n, "nuts", time.perf_counter() - t, post, eta, f"1 chain, {warmup} warmup + {draws} draws")
        if not args.no_svi:
            t = time.perf_counter()
            post = fit(study.sessions, task, method="svi", svi_steps=svi_steps, draws=svi_draws, **common)
            record(n, "svi", time.perf_counter() - t, post, eta, f"{svi_steps} steps, {svi_draws} draws")

        # the model itself: one collapsed log-density (and gradient) against NumPy, same process
        data = habit_hooks.features(study.sessions, task)
        point = {"eta_mean": jnp.float32(0.45), "eta_concentration": jnp.float32(3.0), "eps": jnp.float32(0.1)}
        kwargs = dict(num_participants=data.num_participants, nodes=data.nodes)
        value = jax.jit(lambda r, p: log_density(hm.habit_rows, (r,), kwargs, p)[0])
        value_grad = jax.jit(jax.value_and_grad(lambda p, r: log_density(hm.habit_rows, (r,), kwargs, p)[0]))
        v_jax = float(value(data.rows, point))
        value_grad(point, data.rows)[0].block_until_ready()

        def clock(fn):
            t = time.perf_counter()
            for _ in range(args.repeats):
                out = fn()
            jax.block_until_ready(out)
            return (time.perf_counter() - t) / args.repeats

        jax_s = clock(lambda: value(data.rows, point))
        grad_s = clock(lambda: value_grad(point, data.rows))
        v_np = numpy_log_density(data.rows, data.nodes, data.num_participants, 0.45, 3.0, 0.1)
        np_s = clock(lambda: numpy_log_density(data.rows, data.nodes, data.num_participants, 0.45, 3.0, 0.1))
        assert abs(v_np - v_jax) <= 1e-4 * abs(v_jax) + 1e-2, (v_np, v_jax)
        reference.append({"people": n, "rows": int((np.asarray(data.rows.count) > 0).sum()),
                          "padded_rows": int(data.rows.count.shape[0]), "nodes": int(data.nodes.alpha.shape[0]),
                          "joint_steps": int(len(data.step_row)), "simulate_s": round(sim_s, 2),
                          "jax_value_ms": round(jax_s * 1e3, 3), "jax_value_and_grad_ms": round(grad_s * 1e3, 3),
                          "numpy_value_ms": round(np_s * 1e3, 3), "numpy_over_jax_value": round(np_s / jax_s, 2),
                          "numpy_value_over_jax_value_and_grad": round(np_s / grad_s, 2),
                          "log_density": round(v_jax, 3), "numpy_log_density": round(v_np, 3)})
        print(json.dumps(reference[-1]), file=sys.stderr, flush=True)

    print("\n| people | method | settings | seconds | bulk ESS min (population) | divergences | leapfrog steps / draw | "
          "eta MAE |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows_out:
        nuts = r["method"] == "nuts"
        nuts_part = (f"{r['ess_bulk_min_population']:.0f} | {r['divergences']} | {r['leapfrog_steps_mean']:.1f}" if nuts
                     else "- | - | -")
        print(f"| {r['people']} | {r['method']} | {r['settings']} | {r['seconds']:.1f} | {nuts_part} | {r['eta_mae']:.3f} |")
    print("\n| people | unique rows (padded) | nodes | JAX value ms | JAX value+grad ms | NumPy value ms | NumPy/JAX value | "
          "NumPy value / JAX value+grad |")
    print("|---|---|---|---|---|---|---|---|")
    for r in reference:
        print(f"| {r['people']} | {r['rows']} ({r['padded_rows']}) | {r['nodes']} | {r['jax_value_ms']:.2f} | "
              f"{r['jax_value_and_grad_ms']:.2f} | {r['numpy_value_ms']:.2f} | {r['numpy_over_jax_value']:.1f}x | "
              f"{r['numpy_value_over_jax_value_and_grad']:.1f}x |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"fits": rows_out, "log_density": reference}, f, indent=1)


if __name__ == "__main__":
    main()
