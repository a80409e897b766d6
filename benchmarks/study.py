"""Benchmark of ``dynswitch study`` (a script, not a test).

Runs the study the README reports (10 subjects x 4 conditions x 5 trials, seed 1, with each
subject's familiarisation block) the way ``dynswitch study`` does, one worker per core, and
reports its wall time against the issue's budget (300 s). As a baseline measured in the same
run it records the same number of trials, fixed order and no learner, with
``record_sim_trials`` on the same workers (what recording the study's trials costs with no
online learner, no crossover bookkeeping and no analysis), and prints the ratio.

    python benchmarks/study.py                 # a table for people
    python benchmarks/study.py --json          # one JSON object for scripts
    python benchmarks/study.py --subjects 2    # a quick look
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from dynswitch.analysis.experiments import study as crossover
from dynswitch.capture.session import record_sim_trials

BUDGET_S = 300.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=10)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--familiarisation", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = crossover.StudyConfig(
        subjects=args.subjects,
        trials=args.trials,
        seed=args.seed,
        familiarisation=args.familiarisation,
    )
    d = Path(tempfile.mkdtemp())
    try:
        t0 = time.perf_counter()
        crossover.run_study(cfg, d / "study", jobs=args.jobs)
        study_s = time.perf_counter() - t0
        configs = [
            c for plan in crossover.plans(cfg, d / "study") for _, c, _ in crossover._configs(plan)
        ]
        # the same subjects and trials, fixed order; numbered apart (one directory)
        fixed = [
            dataclasses.replace(c, switching="fixed", trial=k + 1) for k, c in enumerate(configs)
        ]
        t0 = time.perf_counter()
        record_sim_trials(fixed, d / "baseline", jobs=args.jobs)
        base_s = time.perf_counter() - t0
    finally:
        shutil.rmtree(d, ignore_errors=True)
    out = {
        "subjects": args.subjects,
        "trials_per_block": args.trials,
        "trials_recorded": len(configs),
        "jobs": args.jobs,
        "study_wall_s": round(study_s, 2),
        "baseline_fixed_trials_wall_s": round(base_s, 2),
        "ratio_study_to_baseline": round(study_s / base_s, 3),
        "budget_s": BUDGET_S,
        "within_budget": study_s <= BUDGET_S,
    }
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(
            f"study: {out['trials_recorded']} trials ({args.subjects} subjects) in "
            f"{study_s:.1f} s on {args.jobs} workers (budget {BUDGET_S:.0f} s: "
            f"{'within' if out['within_budget'] else 'OVER'})\n"
            f"baseline: the same number of fixed-order trials, record_sim_trials: {base_s:.1f} s\n"
            f"ratio study / baseline: {out['ratio_study_to_baseline']:.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
