"""The robustness study of thesis Fig. 5-5, in full: 18 simulated participants, leave-one-out, eps 0 .. 0.5.

Per left-out participant: the learned type-MOMDP (types by the Bayesian mixture, SVI; rewards
by MaxEnt IRL), the same MOMDP with the expert's rewards, the cross-training MDP of the
user's own demonstrations (the thesis's protocol: prior knowledge contrary to the user's
preference, r = 5, discount 0.9; and ``cross-task``, the team reward as prior, r = 1), and QMDP
on the learned MOMDP, each evaluated exactly against the
user replaying their demonstrated placing actions with a random placing action with
probability eps (`coadapt.studies.robustness`). Prints the accumulated reward per robot and
eps (mean over participants, 95% interval) under the user's true type's preference reward and
under the team reward, the paired differences, what each fold learned, and the time taken.
With several seeds (``--seed 0 1 2 3``: independent studies, one process so that compiled
programs are reused) it prints each study and then the left-out users of all studies pooled.

Run: ``python benchmarks/robustness_study.py [--participants 18] [--types svi|hard-em]
[--human-model counts|chains] [--cross-reward contrary|task|none] [--cross-r 5] [--cross-discount 0.9]
[--random-actions placing|all]
[--evaluation exact|monte-carlo] [--episodes 4000] [--horizon H] [--folds 0 1 ...]
[--seed 0 [1 ...]] [--cache] [--json out.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def print_differences(result) -> None:
    """The paired differences' means and 95% intervals per eps."""
    for measure in result["measures"]:
        print(f"paired differences, {measure} reward (mean [95% interval] per eps)")
        for name, row in result["differences"][measure].items():
            cells = "".join(f"{m:.3f} [{lo:.3f}, {hi:.3f}]".rjust(26) for m, (lo, hi) in zip(row["mean"], row["ci95"]))
            print(f"  {name:<28}{cells}")
        print()


def print_degradation(values: dict, eps, interval) -> None:
    """Per robot: the paired change of each user's preference return from the first eps to the last, mean [95%]."""
    import numpy as np

    print(f"degradation, preference reward: V(eps={eps[-1]:g}) - V(eps={eps[0]:g}) per user, mean [95% interval], "
          f"users losing")
    for robot, v in values.items():
        v = np.asarray(v)
        change = v[:, -1] - v[:, 0]
        mean, (lo, hi) = interval(change)
        print(f"  {robot:<15}{mean:8.3f} [{lo:.3f}, {hi:.3f}]   {int((change < -1e-6).sum())} of {len(change)}")
    print()


def pool(results, interval) -> dict:
    """The left-out users of several studies as one table (each user an independent draw)."""
    import numpy as np

    first = results[0]
    out = {"eps": first["eps"], "robots": first["robots"], "measures": first["measures"],
           "settings": {**first["settings"], "num_folds": sum(r["settings"]["num_folds"] for r in results)},
           "results": {}, "differences": {}}

    def summary(table):
        stats = [interval(table[:, e]) for e in range(table.shape[1])]
        return {"mean": [s[0] for s in stats], "ci95": [list(s[1]) for s in stats]}

    for m in first["measures"]:
        values = {r: np.concatenate([np.asarray(res["results"][m][r]["values"]) for res in results])
                  for r in first["robots"]}
        out["results"][m] = {r: summary(v) for r, v in values.items()}
        out["differences"][m] = {}
        for name in first["differences"][m]:
            a, b = name.split(" - ")
            out["differences"][m][name] = summary(values[a] - values[b])
        out.setdefault("values", {})[m] = values
    return out


def report(result, args, title: str) -> None:
    from coadapt.studies.robustness import format_table

    settings = result["settings"]
    print(f"\n=== {title}: robustness study: {settings['num_participants']} participants "
          f"({settings['num_folds']} left out), types by {settings['types_method']}, MOMDP human model "
          f"{settings['human_model']}, cross-training prior {settings['cross_reward']} (r {settings['cross_r']}, "
          f"discount {settings['cross_discount']}), random actions {args.random_actions}, "
          f"{settings['evaluation']} evaluation ===\n")
    for measure in result["measures"]:
        print(format_table(result, measure))
        print()
    print_differences(result)
    errors = max(max(max(r) for r in result["results"][m][robot]["error"]) for m in result["measures"]
                 for robot in result["robots"])
    print(f"largest evaluation error (exact: truncation bound; Monte Carlo: standard error): {errors:.3g}")
    folds = result["participants"]["folds"]
    right = sum(f["assigned_right"] for f in folds)
    print(f"left-out users whose most probable fitted type is named their own: {right} / {len(folds)}; "
          f"mean prior mass on the true type {sum(f['prior_true'] for f in folds) / len(folds):.4f}; "
          f"training participants named right {sum(f['train_right'] for f in folds) / len(folds):.3f}")
    low = min(min(f["irl_match"]) for f in folds)
    print(f"IRL match rate on the training demonstrations: worst type of any fold {low:.3f}")
    pref = result["results"]["preference"]
    kinds = result["participants"]["type"]
    for robot in result["robots"]:
        v = pref[robot]["values"]
        lose = [kinds[f["participant"]] for f, row in zip(folds, v) if row[-1] < row[0] - 1e-6]
        print(f"  {robot}: users whose preference return at the last eps is below their eps-0 return: {len(lose)} "
              f"({lose.count('efficient')} efficient, {lose.count('safe')} safe)")
    from coadapt.studies.robustness import interval

    print_degradation({r: pref[r]["values"] for r in result["robots"]}, result["eps"], interval)
    secs = result["seconds"]
    print("seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in secs.items()))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=18)
    parser.add_argument("--demonstrations", type=int, default=3)
    parser.add_argument("--deviation", type=float, default=0.05)
    parser.add_argument("--eps", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    parser.add_argument("--types", choices=["svi", "hard-em"], default="svi")
    parser.add_argument("--human-model", choices=["counts", "chains"], default="counts")
    parser.add_argument("--cross-reward", choices=["contrary", "task", "none"], default="contrary")
    parser.add_argument("--cross-r", type=float, default=5.0, help="cross-training reward per demonstrated action")
    parser.add_argument("--cross-discount", type=float, default=0.9,
                        help="cross-training value iteration's discount (negative: the task's)")
    parser.add_argument("--random-actions", choices=["placing", "all"], default="placing")
    parser.add_argument("--evaluation", choices=["exact", "monte-carlo"], default="exact")
    parser.add_argument("--episodes", type=int, default=4000, help="Monte Carlo episodes per evaluation")
    parser.add_argument("--horizon", type=int, default=None, help="Monte Carlo steps per episode")
    parser.add_argument("--folds", type=int, nargs="+", default=None, help="participants to leave out (default all)")
    parser.add_argument("--svi-steps", type=int, default=2000)
    parser.add_argument("--svi-draws", type=int, default=400)
    parser.add_argument("--seed", type=int, nargs="+", default=[0], help="one study per seed")
    parser.add_argument("--cache", action="store_true", help="use the persistent compilation cache")
    parser.add_argument("--quiet", action="store_true", help="no line per fold")
    parser.add_argument("--json", default=None, help="also write the full result as JSON")
    args = parser.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

    started = time.perf_counter()
    if args.cache:
        from coadapt.cache import enable_compilation_cache

        enable_compilation_cache()
    from coadapt.studies.robustness import PLACING, format_table, interval, robustness_study

    results = []
    for seed in args.seed:
        began = time.perf_counter()
        result = robustness_study(
            args.participants, args.demonstrations, args.deviation, tuple(args.eps), seed=seed,
            types_method=args.types, human_model=args.human_model,
            cross_reward=None if args.cross_reward == "none" else args.cross_reward, cross_r=args.cross_r,
            cross_discount=None if args.cross_discount < 0 else args.cross_discount,
            random_actions=PLACING if args.random_actions == "placing" else None, evaluation=args.evaluation,
            num_episodes=args.episodes, horizon=args.horizon, svi_steps=args.svi_steps, svi_draws=args.svi_draws,
            folds=args.folds, progress=not args.quiet)
        result["seconds"]["wall"] = time.perf_counter() - began
        results.append(result)
        report(result, args, f"seed {seed}")
    if len(results) > 1:
        pooled = pool(results, interval)
        print(f"=== pooled over seeds {args.seed}: {pooled['settings']['num_folds']} left-out users ===\n")
        for measure in pooled["measures"]:
            print(format_table(pooled, measure))
            print()
        print_differences(pooled)
        print_degradation(pooled["values"]["preference"], pooled["eps"], interval)
        walls = ", ".join(f"{r['seconds']['wall']:.0f}" for r in results)
        print(f"wall per study: {walls} s")
    print(f"wall incl. imports {time.perf_counter() - started:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results if len(results) > 1 else results[0], f, indent=1)
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
