"""The main job (SPEC section 7): simulate a study, fit BAM, plan, compare robots.

`run_demo` is what ``coadapt demo`` and ``make demo`` run: under two minutes on 2 CPU
cores, figures as PNG in ``out_dir``.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from coadapt._atomic import atomic_path

STUDY = dict(participants=24, sessions=3, alpha_dist="beta:1.2,1.2", eps=0.05, k=3)
EVAL_HUMANS = 1000


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        print(text, file=sys.stderr, flush=True)


def run_demo(out_dir: str = "coadapt-demo", seed: int = 0, quiet: bool = False) -> int:
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coadapt.errors import ConvergenceWarning
    from coadapt.inference import fit
    from coadapt.models import bam
    from coadapt.models.population import sample_alpha
    from coadapt.planning import bam_momdp, prior_from_posterior, solve
    from coadapt.robots import fixed_robot, follow_robot, mutual_robot
    from coadapt.tasks import simulate, table_carrying

    start = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    task = table_carrying()
    keys = jax.random.split(jax.random.PRNGKey(seed), 6)

    # 1. a study: people with unknown adaptability work with the Fixed robot
    n = STUDY["participants"]
    _say(quiet, f"[1/4] simulating a study: {n} participants x {STUDY['sessions']} sessions, BAM k={STUDY['k']}, eps={STUDY['eps']}")
    alpha_true = np.asarray(sample_alpha(STUDY["alpha_dist"], n, keys[0]))
    human = bam.human_policy(task, k=STUDY["k"])
    params = bam.Params.create(alpha_true, eps=STUDY["eps"], preferred_mode=task.preferred_mode)
    logs, _ = simulate(task, fixed_robot(task), human, params, keys[1], num_sessions=STUDY["sessions"])

    # 2. fit BAM (hierarchical Beta population, eps inferred) by NUTS
    _say(quiet, "[2/4] fitting BAM by NUTS (4 chains x 500 draws)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        idata = fit(logs, task, k=STUDY["k"], method="nuts", chains=4, draws=500, warmup=500, seed=seed, progress=not quiet)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    alpha_post = idata.posterior["alpha"].values.reshape(-1, n)
    mean = alpha_post.mean(0)
    lo, hi = np.quantile(alpha_post, [0.05, 0.95], axis=0)
    covered = float(np.mean((lo <= alpha_true) & (alpha_true <= hi)))
    eps_hat = float(idata.posterior["eps"].mean())

    # 3. plan the MOMDP robot with the fitted population as its prior over alpha
    _say(quiet, "[3/4] planning the MOMDP robot with the fitted population as prior")
    grid = np.asarray(bam.DEFAULT_ALPHA_GRID)
    prior = prior_from_posterior(idata, grid)
    momdp = bam_momdp(task, k=STUDY["k"], alpha_grid=grid, eps=eps_hat, prior=prior)
    solution = solve(momdp, progress=not quiet)

    # 4. the robots against fresh people from the same population
    _say(quiet, f"[4/4] running the robots against {EVAL_HUMANS} fresh simulated people")
    fresh = bam.Params.create(np.asarray(sample_alpha(STUDY["alpha_dist"], EVAL_HUMANS, keys[2])), eps=STUDY["eps"],
                              preferred_mode=task.preferred_mode)
    robots = {
        "Fixed": fixed_robot(task),
        "Mutual-adaptation": mutual_robot(task, solution=solution, momdp=momdp),
        "Follow (stand-in for Cross-training)": follow_robot(task),
    }
    results = {}
    for i, (name, robot) in enumerate(robots.items()):
        _, roll = simulate(task, robot, human, fresh, keys[3 + i], num_sessions=1)
        final = np.asarray(roll.final_state[:, 0])
        ret = np.asarray(roll.discounted_return[:, 0])
        results[name] = dict(goal1=float(np.mean(final == task.goal_state("goal1"))),
                             goal2=float(np.mean(final == task.goal_state("goal2"))),
                             value=float(ret.mean()), sem=float(ret.std(ddof=1) / np.sqrt(len(ret))))

    # report
    lines = ["", "coadapt demo: BAM fitted to a simulated table-carrying study", ""]
    lines.append(f"{'participant':>12} {'true alpha':>10} {'post. mean':>10} {'90% interval':>16}")
    for pid, a, m, l, h in zip(logs.participant_ids, alpha_true, mean, lo, hi):
        lines.append(f"{pid:>12} {a:10.2f} {m:10.2f}   [{l:5.2f}, {h:5.2f}]")
    lines.append(f"90% intervals cover the truth for {covered:.0%} of participants; eps = {eps_hat:.3f} (true {STUDY['eps']})")
    lines.append("")
    lines.append(f"MOMDP policy: value at the prior {float(solution.value):.3f}, certified upper bound {float(solution.upper_bound):.3f}")
    lines.append("")
    lines.append(f"{'robot':>38} {'Goal 1':>7} {'Goal 2':>7} {'value (95% CI)':>20}")
    for name, r in results.items():
        lines.append(f"{name:>38} {r['goal1']:7.1%} {r['goal2']:7.1%}   {r['value']:6.2f} ± {1.96 * r['sem']:.2f}")
    print("\n".join(lines))

    # figures
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.errorbar(alpha_true, mean, yerr=[mean - lo, hi - mean], fmt="o", alpha=0.8)
    ax.plot([0, 1], [0, 1], "k--", lw=1)
    ax.set(xlabel="true alpha", ylabel="posterior mean (90% interval)", title="BAM: adaptability recovered")
    _save(fig, out / "alpha_recovery.png")
    fig, ax = plt.subplots(figsize=(7, 4))
    names = list(results)
    g1 = np.array([results[k]["goal1"] for k in names])
    g2 = np.array([results[k]["goal2"] for k in names])
    ax.bar(range(len(names)), g1, label="Goal 1 (better)")
    ax.bar(range(len(names)), g2, bottom=g1, label="Goal 2")
    ax.bar(range(len(names)), 1 - g1 - g2, bottom=g1 + g2, color="lightgrey", label="no goal in 30 steps")
    for i, k in enumerate(names):
        ax.text(i, 1.02, f"value {results[k]['value']:.2f}", ha="center")
    ax.set_xticks(range(len(names)), [k.split(" (")[0] for k in names])
    ax.set(ylabel="share of sessions", ylim=(0, 1.12), title=f"Robots against {EVAL_HUMANS} fresh simulated people")
    ax.legend(loc="center right", fontsize=8)
    _save(fig, out / "goal1_share.png")
    plt.close("all")
    _say(quiet, f"figures in {out}/ ; {time.time() - start:.0f} s in all")
    return 0


def _save(fig, path) -> None:
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
