"""The robustness study of thesis Fig. 5-5, in full: 18 simulated participants, leave-one-out, eps 0 .. 0.5.

Per left-out participant: the learned type-MOMDP (types by the Bayesian mixture, SVI; rewards
by MaxEnt IRL), the same MOMDP with the expert's rewards, the cross-training MDP of the
user's own demonstrations, and QMDP on the learned MOMDP, each evaluated exactly against the
user replaying their demonstrated placing actions with a random placing action with
probability eps (`coadapt.studies.robustness`). Prints the accumulated reward per robot and
eps (mean over participants, 95% interval) under the user's true type's preference reward and
under the team reward, the paired differences, what each fold learned, and the time taken.

Run: ``python benchmarks/robustness_study.py [--participants 18] [--types svi|hard-em]
[--human-model counts|chains] [--cross-reward task|none] [--random-actions placing|all]
[--evaluation exact|monte-carlo] [--episodes 4000] [--horizon H] [--folds 0 1 ...]
[--seed 0] [--cache] [--json out.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=18)
    parser.add_argument("--demonstrations", type=int, default=3)
    parser.add_argument("--deviation", type=float, default=0.05)
    parser.add_argument("--eps", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    parser.add_argument("--types", choices=["svi", "hard-em"], default="svi")
    parser.add_argument("--human-model", choices=["counts", "chains"], default="counts")
    parser.add_argument("--cross-reward", choices=["task", "none"], default="task")
    parser.add_argument("--random-actions", choices=["placing", "all"], default="placing")
    parser.add_argument("--evaluation", choices=["exact", "monte-carlo"], default="exact")
    parser.add_argument("--episodes", type=int, default=4000, help="Monte Carlo episodes per evaluation")
    parser.add_argument("--horizon", type=int, default=None, help="Monte Carlo steps per episode")
    parser.add_argument("--folds", type=int, nargs="+", default=None, help="participants to leave out (default all)")
    parser.add_argument("--svi-steps", type=int, default=2000)
    parser.add_argument("--svi-draws", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", action="store_true", help="use the persistent compilation cache")
    parser.add_argument("--quiet", action="store_true", help="no line per fold")
    parser.add_argument("--json", default=None, help="also write the full result as JSON")
    args = parser.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

    started = time.perf_counter()
    if args.cache:
        from coadapt.cache import enable_compilation_cache

        enable_compilation_cache()
    from coadapt.studies.robustness import PLACING, format_table, robustness_study

    result = robustness_study(
        args.participants, args.demonstrations, args.deviation, tuple(args.eps), seed=args.seed,
        types_method=args.types, human_model=args.human_model,
        cross_reward=None if args.cross_reward == "none" else "task",
        random_actions=PLACING if args.random_actions == "placing" else None, evaluation=args.evaluation,
        num_episodes=args.episodes, horizon=args.horizon, svi_steps=args.svi_steps, svi_draws=args.svi_draws,
        folds=args.folds, progress=not args.quiet)
    elapsed = time.perf_counter() - started
    settings = result["settings"]
    print(f"\nrobustness study: {settings['num_participants']} participants ({settings['num_folds']} left out), "
          f"types by {settings['types_method']}, MOMDP human model {settings['human_model']}, cross-training "
          f"initial reward {settings['cross_reward']}, random actions {args.random_actions}, "
          f"{settings['evaluation']} evaluation\n")
    for measure in result["measures"]:
        print(format_table(result, measure))
        print()
    for measure in result["measures"]:
        print(f"paired differences, {measure} reward (mean [95% interval] per eps)")
        for name, row in result["differences"][measure].items():
            cells = "".join(f"{m:.3f} [{lo:.3f}, {hi:.3f}]".rjust(26) for m, (lo, hi) in zip(row["mean"], row["ci95"]))
            print(f"  {name:<28}{cells}")
        print()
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
    secs = result["seconds"]
    print("seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in secs.items()) + f"; wall incl. imports {elapsed:.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
