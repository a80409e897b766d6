"""Benchmark of ``dynswitch sweep`` on Ray (a script, not a test).

Scaling: the same sweep (``--configs`` configurations x ``--subjects`` simulated subjects,
cross-validated) run three ways in this process, each into a fresh directory, in
``--repeats`` interleaved rounds (medians reported; the machine is shared):

1. baseline: every cell in this process, one after the other (no engine, no Ray);
2. Ray with 1 worker (a private in-process Ray instance, 1 CPU);
3. Ray with 2 workers (2 CPUs).

It prints the wall times (Ray's start-up reported apart), the ratio 1 worker / 2 workers
(the issue asks >= 1.7x), the engine's per-task overhead ((Ray 1 worker - baseline) / cells:
scheduling, shipping each cell and its result, and each new worker process loading the
numba kernels once), the engine's cost of an empty task (``--noop-tasks`` tasks that return
their argument, against calling the function in a loop), and checks that the tables are
equal.

``--cluster``: the issue's "done when" run instead. A two-node Ray cluster on this machine
(a head and a worker node, one CPU each, bound to 127.0.0.1) runs a sweep of 24
configurations over 3 simulated subjects through ``dynswitch sweep --address``; once a few
cells are finished the worker node is killed (SIGKILL to its process group: raylet, object
store and running workers). The sweep must complete, and its table must equal a
single-process run of the same SPEC, whose wall time is reported too.

    python benchmarks/sweep.py                 # scaling, a table for people
    python benchmarks/sweep.py --json          # one JSON object for scripts
    python benchmarks/sweep.py --cluster       # the killed-worker run
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import polars as pl

from dynswitch.analysis.engine import LocalEngine, RayEngine
from dynswitch.analysis.experiments import sweep as sw

ROOT = Path(__file__).resolve().parent.parent
GRID = {
    "lambda_": [0.9, 0.99, 0.999],
    "gamma": [0.98, 0.992],
    "trace": ["replacing", "accumulating"],
    "algorithm": ["td_lambda", "true_online"],
}


SIZES = {1: (1, 1, 1, 1), 2: (1, 2, 1, 1), 4: (1, 2, 2, 1), 6: (3, 2, 1, 1), 8: (1, 2, 2, 2),
         12: (3, 2, 2, 1), 24: (3, 2, 2, 2)}  # fmt: skip
"""Configurations -> how many values of each GRID setting the sub-grid takes."""


def spec_text(configs: int, subjects: int, trials: int, duration: float, folds: int,
              passes: int) -> str:  # fmt: skip
    """A SPEC whose grid is the first values of each GRID setting, ``configs`` in all."""
    if configs not in SIZES:
        raise SystemExit(f"--configs is one of {sorted(SIZES)}")
    lines = [
        "[data]",
        f"simulate = {{ subjects = {subjects}, trials = {trials}, seed = 1, "
        f"duration = {duration} }}",
        "[grid]",
    ]
    for (k, values), n in zip(GRID.items(), SIZES[configs], strict=True):
        lines.append(f"{k} = {json.dumps(values[:n])}")
    lines += ["[cv]", f"folds = {folds}", f"passes = {passes}", ""]
    return "\n".join(lines)


def timed_sweep(spec: sw.Spec, out: Path, engine) -> tuple[float, pl.DataFrame]:
    t0 = time.perf_counter()
    res = sw.run_sweep(spec, out, engine, jobs=1)
    wall = time.perf_counter() - t0
    if res.failed or res.stopped or res.done != res.cells:
        raise SystemExit(f"sweep incomplete: {res}")
    return wall, pl.read_parquet(out / sw.TABLE)


def scaling(args: argparse.Namespace, work: Path) -> dict:
    spec_path = work / "spec.toml"
    spec_path.write_text(
        spec_text(args.configs, args.subjects, args.trials, args.duration, args.folds, args.passes)
    )
    spec = sw.load_spec(spec_path)
    data = work / "data"
    # the recordings once, shared by the three runs (each reads them as given data)
    sw.simulate(spec.data.simulate, data, jobs=os.cpu_count() or 1)
    spec = sw.load_spec(spec_path, data)
    cells = len(spec.configs) * args.subjects
    runs: dict[str, list[float]] = {"baseline": [], "ray_1": [], "ray_2": []}
    starts: dict[str, list[float]] = {"ray_1": [], "ray_2": []}
    tables: dict[str, pl.DataFrame] = {}
    # interleaved rounds (baseline, 1 worker, 2 workers), medians: the machine is shared
    for r in range(args.repeats):
        with LocalEngine(1) as e:
            wall, tables["baseline"] = timed_sweep(spec, work / f"base-{r}", e)
        runs["baseline"].append(wall)
        for n in (1, 2):
            t0 = time.perf_counter()
            with RayEngine(workers=n) as e:
                starts[f"ray_{n}"].append(time.perf_counter() - t0)
                wall, tables[f"ray_{n}"] = timed_sweep(spec, work / f"ray{n}-{r}", e)
            runs[f"ray_{n}"].append(wall)
        # the engine alone: tasks that do nothing, against calling the function in a loop
        items = list(range(args.noop_tasks))
        t0 = time.perf_counter()
        for i in items:
            _noop(i)
        loop_s = time.perf_counter() - t0
        with RayEngine(workers=1) as e:
            e.map(_noop, items[:20])  # the worker started and warm
            t0 = time.perf_counter()
            e.map(_noop, items)
            runs.setdefault("noop_task_ms", []).append(
                1000 * (time.perf_counter() - t0 - loop_s) / len(items)
            )
    noop = runs.pop("noop_task_ms")
    med = {k: statistics.median(v) for k, v in runs.items()}
    out: dict = {"cells": cells, "repeats": args.repeats}
    for k, v in runs.items():
        out[f"{k}_s"] = round(med[k], 3)
        out[f"{k}_runs_s"] = [round(x, 2) for x in v]
    for k, v in starts.items():
        out[f"{k}_start_s"] = round(statistics.median(v), 3)
    out["ratio_1_over_2"] = round(med["ray_1"] / med["ray_2"], 3)
    out["ratio_per_round"] = [
        round(a / b, 3) for a, b in zip(runs["ray_1"], runs["ray_2"], strict=True)
    ]
    out["overhead_per_task_ms"] = round(1000 * (med["ray_1"] - med["baseline"]) / cells, 1)
    out["overhead_per_round_ms"] = [
        round(1000 * (a - b) / cells, 1)
        for a, b in zip(runs["ray_1"], runs["baseline"], strict=True)
    ]
    out["engine_overhead_per_empty_task_ms"] = round(statistics.median(noop), 3)
    out["engine_overhead_per_empty_task_runs_ms"] = [round(x, 3) for x in noop]
    out["baseline_per_cell_s"] = round(med["baseline"] / cells, 3)
    out["tables_equal"] = bool(
        tables["ray_1"].equals(tables["baseline"]) and tables["ray_2"].equals(tables["baseline"])
    )
    return out


def _noop(i: int) -> int:
    return i


def _cluster_module():
    path = ROOT / "tests" / "helpers" / "ray_cluster.py"
    spec = importlib.util.spec_from_file_location("ray_cluster", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def cluster_run(args: argparse.Namespace, work: Path) -> dict:
    rc = _cluster_module()
    spec_path = work / "spec.toml"
    spec_path.write_text(spec_text(24, 3, args.trials, args.duration, args.folds, args.passes))
    spec = sw.load_spec(spec_path)
    data = work / "data"
    sw.simulate(spec.data.simulate, data, jobs=os.cpu_count() or 1)
    spec = sw.load_spec(spec_path, data)
    with LocalEngine(1) as e:
        single_s, single = timed_sweep(spec, work / "single", e)
    env = rc.env()
    env["PYTHONPATH"] = str(ROOT.parent) + os.pathsep + env.get("PYTHONPATH", "")
    out_dir = work / "cluster"
    result: dict = {
        "configurations": len(spec.configs),
        "subjects": 3,
        "cells": len(spec.configs) * 3,
        "single_process_s": round(single_s, 3),
    }
    with rc.cluster(workers=1) as c:
        cmd = [sys.executable, "-m", "dynswitch.cli", "sweep", str(spec_path), "--out",
               str(out_dir), "--data", str(data), "--address", c.address]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)  # fmt: skip
        cells_dir = out_dir / sw.CELLS
        while proc.poll() is None:
            done = len(list(cells_dir.glob("*.parquet"))) if cells_dir.is_dir() else 0
            if done >= args.kill_after:
                break
            time.sleep(0.05)
        result["cells_done_when_killed"] = done
        result["killed_at_s"] = round(time.perf_counter() - t0, 3)
        c.kill_worker(0)
        stdout, stderr = proc.communicate(timeout=1800)
        result["cluster_s"] = round(time.perf_counter() - t0, 3)
        result["exit"] = proc.returncode
        result["cli"] = stdout.strip().splitlines()[-2:] if stdout.strip() else stderr[-400:]
    table = pl.read_parquet(out_dir / sw.TABLE)
    result["rows"] = table.height
    result["table_equals_single_process"] = bool(table.equals(single))
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=8)
    ap.add_argument("--subjects", type=int, default=3)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="interleaved rounds (medians)")
    ap.add_argument("--noop-tasks", type=int, default=500, help="empty tasks per round")
    ap.add_argument("--cluster", action="store_true", help="the killed-worker run")
    ap.add_argument("--kill-after", type=int, default=6, help="cells finished before the kill")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="sweep-bench-"))
    try:
        out = cluster_run(args, work) if args.cluster else scaling(args, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    out["load_average_1min_at_end"] = round(os.getloadavg()[0], 2)
    out["cpus"] = os.cpu_count()
    out["setup"] = (
        f"{args.trials} trials of {args.duration:g} s per subject, {args.folds} folds, "
        f"{args.passes} passes, the paper's tile coder"
    )
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:>30}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
