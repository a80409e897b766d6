"""Benchmark of simulated recording (a script, not a test).

Records 10 simulated trials (seed 7) the way ``dynswitch record --trials 10`` does, once
with one worker (the figure per core) and once with one worker per core, in turn in each
repeat, and reports the wall times, the rig time recorded and their ratio (x real time). As a
baseline measured in the same run it writes the same data volume as raw numpy arrays
(``np.save`` of the signals, servo registers, EMG and control values of every step), which is
what recording costs with no simulation, no typed messages and no MCAP. The one-worker run
also reports its CPU time (the process's own, which other work on a busy machine inflates
less than the wall time) as microseconds a step and x real time of CPU.

The first run of a fresh install also compiles the simulator's numba kernels (one to two
seconds, then cached); run the script twice, or read the later repeats.

On a machine whose speed drifts (a shared host), compare two versions of the code in the
same run: ``--against DIR`` (DIR holds another checkout's ``dynswitch`` package, e.g. a git
worktree of an older commit) alternates fresh processes of this code and that one, one
worker each, and prints each round's x real time per core, their ratio, and the time of a
fixed pure-Python loop before the round (the machine's speed then).

    python benchmarks/record.py            # a table for people
    python benchmarks/record.py --json     # one JSON object for scripts
    git worktree add /tmp/old/dynswitch COMMIT && python benchmarks/record.py --against /tmp/old
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trials


def raw_numpy_baseline(steps: list[int], out: Path) -> float:
    """Seconds to write, per trial, arrays as large as its recording holds."""
    t0 = time.perf_counter()
    for k, n in enumerate(steps):
        np.save(out / f"signals-{k}.npy", np.random.default_rng(k).random((n, 68)))
        np.save(out / f"servos-{k}.npy", np.zeros((n, 4, 18)))
        np.save(out / f"emg-{k}.npy", np.zeros((3, 40 * n), dtype=np.float32))
        np.save(out / f"control-{k}.npy", np.zeros((n, 16)))
    return time.perf_counter() - t0


def reference_loop_ms() -> float:
    """The machine's speed now: milliseconds of CPU for a fixed pure-Python loop (best of
    3). A shared host that throttles this machine shows here as well as in the figures."""
    best = math.inf
    for _ in range(3):
        t0 = time.process_time()
        s = 0
        for i in range(3_000_000):
            s += i * i % 7
        best = min(best, time.process_time() - t0)
    return best * 1e3


def against(args: argparse.Namespace) -> int:
    """Rounds of this code and the code under ``args.against``, each in a fresh process
    with one worker, in turn; each round's figures and the ratio of this to that."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--json", "--repeats", "1",
           "--jobs", "1", "--trials", str(args.trials), "--seed", str(args.seed)]  # fmt: skip
    other_path = str(Path(args.against).resolve())
    rows = []
    for k in range(args.repeats):
        row: dict[str, float] = {"reference_loop_ms": round(reference_loop_ms(), 1)}
        for name, path in (("this", ""), ("other", other_path)):
            env = dict(os.environ)
            if path:
                env["PYTHONPATH"] = os.pathsep.join(p for p in (path, env.get("PYTHONPATH")) if p)
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            got = json.loads(done.stdout)
            row[name] = got["x_real_time_per_core"]
            # of the process's CPU time, which time the host takes back does not inflate
            row[f"{name}_cpu"] = got["x_real_time_per_core_cpu"]
        row["ratio"] = row["this"] / row["other"]
        row["ratio_cpu"] = row["this_cpu"] / row["other_cpu"]
        rows.append(row)
        if not args.json:
            print(
                f"round {k + 1}: this {row['this']:.0f}x, {other_path}: {row['other']:.0f}x "
                f"real time per core, ratio {row['ratio']:.2f}; of CPU time "
                f"{row['this_cpu']:.0f}x and {row['other_cpu']:.0f}x, ratio {row['ratio_cpu']:.2f} "
                f"(reference loop {row['reference_loop_ms']:.0f} ms)"
            )
    out = {
        "against": other_path,
        "rounds": rows,
        **{
            f"median_{key}": round(float(np.median([r[key] for r in rows])), 2)
            for key in ("this", "other", "ratio", "this_cpu", "other_cpu", "ratio_cpu")
        },
    }
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(
            f"median of {len(rows)} rounds: this {out['median_this']:.0f}x, other "
            f"{out['median_other']:.0f}x real time per core, ratio {out['median_ratio']:.2f} "
            f"(rounds {min(r['ratio'] for r in rows):.2f}-{max(r['ratio'] for r in rows):.2f}); "
            f"of CPU time this {out['median_this_cpu']:.0f}x, other "
            f"{out['median_other_cpu']:.0f}x, ratio {out['median_ratio_cpu']:.2f}"
        )
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--against", metavar="DIR", help="compare with the dynswitch under DIR")
    args = ap.parse_args()
    if args.against:
        return against(args)
    walls, walls_one, cpus_one, bases = [], [], [], []
    steps: list[int] = []
    configs = [RecordConfig(seed=args.seed, trial=i + 1) for i in range(args.trials)]
    for _ in range(args.repeats):
        d = Path(tempfile.mkdtemp())
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            results = record_sim_trials(configs, d / "one", jobs=1)
            walls_one.append(time.perf_counter() - t0)
            cpus_one.append(time.process_time() - c0)
            if args.jobs > 1:
                t0 = time.perf_counter()
                record_sim_trials(configs, d / "rec", jobs=args.jobs)
                walls.append(time.perf_counter() - t0)
            else:  # one worker: the run above
                walls.append(walls_one[-1])
            steps = [r.steps for _, r in results]
            (d / "raw").mkdir()
            bases.append(raw_numpy_baseline(steps, d / "raw"))
        finally:
            shutil.rmtree(d)
    rig_s = sum(steps) / 50.0
    wall = float(np.median(walls))
    wall_one = float(np.median(walls_one))
    base = float(np.median(bases))
    cpu_one = float(np.median(cpus_one))
    out = {
        "trials": args.trials,
        "jobs": args.jobs,
        "rig_time_s": rig_s,
        "median_wall_s": round(wall, 3),
        "min_wall_s": round(min(walls), 3),
        "x_real_time": round(rig_s / wall, 1),
        "one_worker_median_wall_s": round(wall_one, 3),
        "x_real_time_per_core": round(rig_s / wall_one, 1),
        "x_real_time_per_core_runs": [round(rig_s / w, 1) for w in walls_one],
        "us_per_step_one_worker": round(wall_one / sum(steps) * 1e6, 1),
        "one_worker_median_cpu_s": round(cpu_one, 3),
        "cpu_us_per_step_one_worker": round(cpu_one / sum(steps) * 1e6, 1),
        "x_real_time_per_core_cpu": round(rig_s / cpu_one, 1),
        "load_average": round(os.getloadavg()[0], 2),
        "raw_numpy_baseline_s": round(base, 3),
        "ratio_to_raw_numpy": round(wall / base, 1),
        "ratio_to_raw_numpy_one_worker": round(wall_one / base, 1),
    }
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(
            f"recorded {args.trials} trials ({rig_s:.0f} s of rig time), median of {args.repeats}"
        )
        print(
            f"  one worker: {wall_one:.2f} s  ({rig_s / wall_one:.0f}x real time per core, "
            f"{wall_one / sum(steps) * 1e6:.0f} us a step)"
        )
        print(
            f"  one worker's CPU time: {cpu_one:.2f} s  ({rig_s / cpu_one:.0f}x real time per "
            f"core of CPU, {cpu_one / sum(steps) * 1e6:.0f} us a step)"
        )
        print(f"  {args.jobs} workers: {wall:.2f} s  ({rig_s / wall:.0f}x real time)")
        print(
            f"  raw numpy writes of the same data: {base:.3f} s  "
            f"(ratios {wall_one / base:.0f}x one worker, {wall / base:.0f}x {args.jobs} workers)"
        )
        print(f"  load average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
