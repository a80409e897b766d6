"""Benchmark of a first run against a later one (a script, not a test).

Runs ``dynswitch reproduce`` (the quick start's command; smaller with the options below) in
fresh processes, in turn cold and warm: cold on an empty numba cache of its own
(``NUMBA_CACHE_DIR``, so the package's ``__pycache__`` is left as it is), warm on the cache
the cold run filled. The warm run is the baseline; it prints each pair, the medians and the
ratio cold / warm (the issue asks for at most 1.3), and how long each cold run spent before
its first stage (compiling the learner: the line ``compiling the learner (first run only)``
is checked to appear in every cold run and in no warm one).

    python benchmarks/first_run.py                          # the quick start, 3 pairs
    python benchmarks/first_run.py --trials 4 --no-sensitivity --repeats 1   # a quick look
    python benchmarks/first_run.py --json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import dynswitch

ROOT = Path(dynswitch.__file__).resolve().parent
MESSAGE = "compiling the learner (first run only)"


def _run(args: list[str], out: Path, cache: Path) -> dict:
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(cache)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT.parent), *filter(None, [env.get("PYTHONPATH")])])
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "dynswitch.cli", "reproduce", "--out", str(out), *args],
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"reproduce failed: {res.stderr.strip().splitlines()[-1:]}")
    took = re.search(r"reproduce took ([0-9.]+) s", res.stdout)
    stages = [float(s) for s in re.findall(r" in ([0-9.]+) s$", res.stderr, re.M)]
    total = float(took.group(1)) if took else wall
    return {
        "wall_s": round(wall, 2),
        "before_first_stage_s": round(total - sum(stages), 2) if stages else None,
        "said_compiling": MESSAGE in res.stderr,
        "load_average": os.getloadavg()[0],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=None)
    ap.add_argument("--passes", type=int, default=None)
    ap.add_argument("--no-sensitivity", action="store_true")
    ap.add_argument("--repeats", type=int, default=3, help="cold/warm pairs")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    args = []
    if a.trials is not None:
        args += ["--trials", str(a.trials)]
    if a.passes is not None:
        args += ["--passes", str(a.passes)]
    if a.no_sensitivity:
        args.append("--no-sensitivity")
    pairs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.repeats):
            cache = Path(tmp) / f"cache-{k}"
            cold = _run(args, Path(tmp) / f"cold-{k}", cache)
            warm = _run(args, Path(tmp) / f"warm-{k}", cache)
            pairs.append({"cold": cold, "warm": warm})
            if not a.json:
                print(
                    f"pair {k + 1}: cold {cold['wall_s']:.1f} s (compiling "
                    f"{cold['before_first_stage_s']} s), warm {warm['wall_s']:.1f} s, "
                    f"ratio {cold['wall_s'] / warm['wall_s']:.2f}, load {cold['load_average']:.1f}"
                )
    cold_m = statistics.median(p["cold"]["wall_s"] for p in pairs)
    warm_m = statistics.median(p["warm"]["wall_s"] for p in pairs)
    ok = all(p["cold"]["said_compiling"] and not p["warm"]["said_compiling"] for p in pairs)
    out = {
        "pairs": pairs,
        "cold_median_s": cold_m,
        "warm_median_s": warm_m,
        "ratio": round(cold_m / warm_m, 3),
        "message_only_when_compiling": ok,
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(
            f"medians: cold {cold_m:.1f} s, warm {warm_m:.1f} s, ratio {out['ratio']:.2f} "
            f"(target <= 1.3); the message only when compiling: {ok}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
