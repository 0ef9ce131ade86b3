"""The main job (SPEC section 7): simulate a study, fit BAM, plan, compare robots.

The robots are compared by Study 2 of the BAM paper (`coadapt.studies.mutual_adaptation`),
with the Mutual-adaptation robot planned on the fitted population and the real
Cross-training robot (forward and rotation phases per person, then its learned policy).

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
EVAL_HUMANS = 300
NEVER_ADAPTING = 50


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
    from coadapt.robots import fixed_robot
    from coadapt.studies.mutual_adaptation import mutual_adaptation_study
    from coadapt.studies.registry import table
    from coadapt.tasks import simulate, table_carrying

    start = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    task = table_carrying()
    keys = jax.random.split(jax.random.PRNGKey(seed), 6)  # 6: the same training study as before Study 2 came in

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

    # 4. Study 2 (BAM paper Sec. VI-VII) with this robot: fresh people from the same population,
    # two rounds with each of the Fixed, this Mutual-adaptation and the Cross-training robot
    _say(quiet, f"[4/4] Study 2: the Fixed, Mutual-adaptation and Cross-training robots against {EVAL_HUMANS} fresh "
                f"simulated people (two rounds each; cross-training learns each person's model)")
    study2 = mutual_adaptation_study(participants=EVAL_HUMANS, seed=seed + 1, alpha_dist=STUDY["alpha_dist"],
                                     eps=STUDY["eps"], k=STUDY["k"], never_adapting=NEVER_ADAPTING, momdp=momdp,
                                     solution=solution)
    results = study2["robots"]

    # report
    lines = ["", "coadapt demo: BAM fitted to a simulated table-carrying study", ""]
    lines.append(f"{'participant':>12} {'true alpha':>10} {'post. mean':>10} {'90% interval':>16}")
    for pid, a, m, l, h in zip(logs.participant_ids, alpha_true, mean, lo, hi):
        lines.append(f"{pid:>12} {a:10.2f} {m:10.2f}   [{l:5.2f}, {h:5.2f}]")
    lines.append(f"90% intervals cover the truth for {covered:.0%} of participants; eps = {eps_hat:.3f} (true {STUDY['eps']})")
    lines.append("")
    lines.append(f"MOMDP policy: value at the prior {float(solution.value):.3f}, certified upper bound {float(solution.upper_bound):.3f}")
    lines.append("")
    lines.append(f"Study 2 (final round; {EVAL_HUMANS} people, alpha ~ {STUDY['alpha_dist']}):")
    lines.append(table("share at Goal 1", study2))
    lines.append("")
    lines.append(f"{'robot':>18} {'team reward (95% CI)':>22} {'never-adapting people: at their Goal 2, disagreed':>52}")
    for name, r in results.items():
        r_lo, r_hi = r["reward"]["ci95"]
        na = r["never_adapting"]
        lines.append(f"{name:>18} {r['reward']['mean']:8.2f} [{r_lo:5.2f}, {r_hi:5.2f}] {na['goal2_share']:>27.0%} "
                     f"{na['disagree_share']['mean']:>11.0%} of steps")
    print("\n".join(lines))

    # figures
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.errorbar(alpha_true, mean, yerr=[mean - lo, hi - mean], fmt="o", alpha=0.8)
    ax.plot([0, 1], [0, 1], "k--", lw=1)
    ax.set(xlabel="true alpha", ylabel="posterior mean (90% interval)", title="BAM: adaptability recovered")
    _save(fig, out / "alpha_recovery.png")
    fig, ax = plt.subplots(figsize=(7, 4))
    names = list(results)
    share = np.array([results[k]["goal1_share"] for k in names])
    ci = np.array([results[k]["ci95"] for k in names])
    ax.bar(range(len(names)), share, yerr=np.clip([share - ci[:, 0], ci[:, 1] - share], 0, None), capsize=4,
           label="simulated (95% CI)")
    ax.scatter(range(len(names)), [study2["paper"][k] for k in names], color="k", marker="_", s=600, zorder=3,
               label="BAM paper")
    ax.set_xticks(range(len(names)), names)
    ax.set(ylabel="share who ended at Goal 1", ylim=(0, 1.05), title=f"Study 2: {EVAL_HUMANS} fresh simulated people")
    ax.legend(loc="upper right", fontsize=8)
    _save(fig, out / "goal1_share.png")
    plt.close("all")
    _say(quiet, f"figures in {out}/ ; {time.time() - start:.0f} s in all")
    return 0


def _save(fig, path) -> None:
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
