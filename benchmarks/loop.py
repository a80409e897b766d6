"""The 50 Hz loop at real time: the simulated arm over the emulated Protocol 1.0 bus, with
online learning and adaptive switching, recorded to MCAP.

Prints the loop's lateness (p50, p99, max), overruns and compute time per step, beside a
baseline measured in the same run: a bare drift-free 50 Hz schedule on the same clock that
does no work, so the ratio shows what the loop adds to the machine's own timer jitter.

    python benchmarks/loop.py                      # 60 s, the figure of the quality bar
    python benchmarks/loop.py --faults 'drop=0.01,checksum=0.01,overload@20:4,drop@30:2:100'
    python benchmarks/loop.py --seconds 10 --json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from dynswitch.capture.config import RecordConfig
from dynswitch.capture.rig import RigConfig, realtime_priority, record_trial
from dynswitch.learn import Horde, LearnerConfig
from dynswitch.schemas import topics

STEP_NS = topics.STEP_NS


def bare_schedule(seconds: float, priority: int) -> np.ndarray:
    """Lateness (ns) of an empty drift-free 50 Hz schedule: the timer's own jitter."""
    n = int(seconds * 50)
    late = np.empty(n, dtype=np.int64)
    with realtime_priority(priority):
        t0 = time.monotonic_ns()
        for k in range(n):
            deadline = t0 + k * STEP_NS
            now = time.monotonic_ns()
            if now < deadline:
                time.sleep((deadline - now) / 1e9)
            late[k] = time.monotonic_ns() - deadline
    return late


def summarise(path: Path) -> dict:
    """Timing and fault counts from the recording itself."""
    compute, bus = [], {"retries": 0, "timeouts": 0, "checksum_errors": 0, "errors": 0}
    faults, counts = [], {}
    not_ok = 0
    with open(path, "rb") as f:
        for _, ch, _, m in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
            if ch.topic == topics.CONTROL:
                compute.append(m.timing.compute_ns)
            elif ch.topic == topics.SERVOS:
                for k in bus:
                    bus[k] += getattr(m.bus, k)
                not_ok += sum(not s.ok for s in m.servos)
            elif ch.topic == topics.EVENTS and m.kind == 7:
                faults.append(m.text)
    c = np.asarray(compute) / 1e6
    return {
        "messages": counts,
        "compute_ms": {
            "p50": float(np.percentile(c, 50)),
            "p99": float(np.percentile(c, 99)),
            "max": float(c.max()),
        },
        "bus": bus,
        "servo_reads_not_ok": not_ok,
        "fault_events": len(faults),
        "fault_examples": faults[:5],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--baseline-seconds", type=float, default=10.0)
    ap.add_argument("--faults", default="", help="fault plan for the emulated bus")
    ap.add_argument("--rt-priority", type=int, default=50, help="as record's; 0: normal")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()

    base = bare_schedule(a.baseline_seconds, a.rt_priority) / 1e6
    learner = Horde(LearnerConfig())
    cfg = RecordConfig(seed=a.seed, duration_s=a.seconds, realtime=True, switching="adaptive")
    rig = RigConfig(servo_port="emulated", servo_faults=a.faults, rt_priority=a.rt_priority)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "trial-01.mcap"
        t = time.perf_counter()
        res = record_trial(cfg, rig, path, learner=learner)
        wall = time.perf_counter() - t
        rec = summarise(path)
    late = np.asarray(res.lateness_ns) / 1e6
    out = {
        "seconds": a.seconds,
        "steps": res.steps,
        "wall_s": wall,
        "reason": res.reason,
        "faults_plan": a.faults,
        "rt_priority": a.rt_priority,
        "lateness_ms": {
            "p50": float(np.percentile(late, 50)),
            "p99": float(np.percentile(late, 99)),
            "max": float(late.max()),
        },
        "overruns": res.overruns,
        "baseline_lateness_ms": {
            "p50": float(np.percentile(base, 50)),
            "p99": float(np.percentile(base, 99)),
            "max": float(base.max()),
        },
        "learner_steps": learner.n_steps,
        "presses": res.presses,
        **rec,
    }
    out["p99_ratio_to_baseline"] = out["lateness_ms"]["p99"] / max(
        out["baseline_lateness_ms"]["p99"], 1e-9
    )
    if a.json:
        print(json.dumps(out, sort_keys=True))
        return
    L, B = out["lateness_ms"], out["baseline_lateness_ms"]
    print(
        f"real-time loop, emulated AX-12 bus, online learning, adaptive switching: "
        f"{res.steps} steps in {wall:.1f} s ({res.reason})"
    )
    print(
        f"  lateness  p50 {L['p50']:.3f} ms  p99 {L['p99']:.3f} ms  max {L['max']:.3f} ms; "
        f"overruns {res.overruns}  (quality bar: p99 <= 2 ms, 0 overruns)"
    )
    print(
        f"  baseline  p50 {B['p50']:.3f} ms  p99 {B['p99']:.3f} ms  max {B['max']:.3f} ms "
        f"(empty 50 Hz schedule); p99 ratio {out['p99_ratio_to_baseline']:.2f}"
    )
    C = out["compute_ms"]
    print(
        f"  compute   p50 {C['p50']:.3f} ms  p99 {C['p99']:.3f} ms  max {C['max']:.3f} ms "
        f"of the 20 ms step"
    )
    print(
        f"  bus       {out['bus']}; servo reads not ok {out['servo_reads_not_ok']}; "
        f"fault events {out['fault_events']}"
    )
    print(f"  topics    {out['messages']}")


if __name__ == "__main__":
    main()
