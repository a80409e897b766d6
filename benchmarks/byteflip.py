"""Every reader against a single changed byte at every position of a small recording.

A script, not a test (the suite runs a bounded sample of the same cases through
:func:`try_damage`, see ``tests/replay/test_integrity.py``). It writes a 2.2 s recording through our
recorder (signals, control, EMG, events and predictions: three chunks and a summary), then
for each byte position changes that byte and runs each reader (``info``/``describe``,
``load``, ``load_predictions``, ``recover``). Each either returns exactly the original
content, or reports damage (a problem, a warning, a refusal): anything else is a silent loss,
and any exception but our one-line ``DynswitchError`` is a traceback. Both must be 0.
``recover`` must also never copy a message the original did not hold.

    python benchmarks/byteflip.py              # every byte, one change each
    python benchmarks/byteflip.py --multi 500  # and 500 random multi-byte damages
    python benchmarks/byteflip.py --json       # one JSON object for scripts
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from dynswitch.capture import messages
from dynswitch.capture.recorder import Recorder
from dynswitch.replay.info import describe
from dynswitch.replay.recording import load, load_predictions
from dynswitch.replay.recover import recover
from dynswitch.replay.scan import read_messages, scan
from dynswitch.schemas import topics
from dynswitch.schemas.errors import DynswitchError

TOPICS = (topics.SIGNALS, topics.CONTROL, topics.EMG, topics.EVENTS, topics.PREDICTIONS)
READERS = ("info", "load", "predictions", "recover")


def make_recording(path: Path, steps: int = 60, seed: int = 0) -> Path:
    """A small recording of ``steps`` 50 Hz steps of every reader's topics (seeded), in
    chunks of 0.4 s; values on a coarse grid so that it compresses as a recording does."""
    rng = np.random.default_rng(seed)

    def grid(n: int) -> np.ndarray:
        return np.round(rng.random(n), 1)

    t0 = 1_600_000_000_000_000_000
    meta = {"dynswitch": {"schema_version": str(topics.SCHEMA_VERSION), "trial": "1"}}
    with Recorder(path, meta, topic_names=TOPICS, force=True, flush_interval_s=0.4) as rec:
        for i in range(steps):
            t = t0 + i * topics.STEP_NS
            raw = grid(32)
            rec.write_bytes(
                topics.SIGNALS, messages.signals_bytes(i, raw, raw, grid(4), True, 0), t, t
            )
            sel = int(rng.integers(0, 4))
            order = tuple(int(j) for j in rng.permutation(4))
            rec.write(
                topics.CONTROL,
                messages.control(i, sel, order, 0, False, grid(4), "fixed", (0, 0, 0, 0)),
                t,
                t,
            )
            block = grid(12).reshape(3, 4).astype(np.float32)
            rec.write(
                topics.EMG,
                messages.emg_block(i, block, 4 * i, 0, 200.0, ("ch0", "ch1", "ch2")),
                t,
                t,
            )
            rec.write(
                topics.PREDICTIONS,
                messages.predictions(i, grid(4), grid(4), order, sel),
                t,
                t,
            )
            if i % 25 == 0:
                rec.write(topics.EVENTS, messages.event(i, "note", 0, f"step {i}"), t, t)
    return path


def _digest(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(repr(p).encode())
    return h.hexdigest()


def _info(p: Path, out: Path) -> tuple[str, bool]:
    d = describe(p)
    flagged = bool(d.pop("damaged")) or bool(d.pop("problems"))
    for k in ("path", "size_bytes"):
        d.pop(k)
    return _digest(json.dumps(d, sort_keys=True)), flagged


def _load(p: Path, out: Path) -> tuple[str, bool]:
    t = load(p)
    arrays = (
        t.log_time_ns, t.step, t.raw, t.signals, t.activity, t.valid, t.selected,
        t.order_in_force, t.presses, t.velocity, t.emg, t.emg_first_index, t.predictions,
    )  # fmt: skip
    return _digest(*arrays, t.events, t.metadata), bool(t.warnings)


def _predictions(p: Path, out: Path) -> tuple[str, bool]:
    t = load_predictions(p)
    arrays = (t.log_time_ns, t.step, t.prediction, t.normalised, t.order, t.selected)
    return _digest(*arrays, t.pass_number, t.metadata), bool(t.warnings)


def message_set(p: Path) -> set[tuple]:
    """Every message of ``p`` as (topic, log time, publish time, sequence, data)."""
    res = scan(p)
    return {
        (res.topic_of(m.channel_id), m.log_time, m.publish_time, m.sequence, m.data)
        for m in read_messages(res)
    }


def _recover(p: Path, out: Path) -> tuple[str, bool]:
    rep = recover(p, out, force=True)
    got = message_set(out)
    return _digest(sorted(got), scan(out).metadata), bool(rep.problems) or not rep.was_complete


_RUN: dict[str, Callable[[Path, Path], tuple[str, bool]]] = {
    "info": _info,
    "load": _load,
    "predictions": _predictions,
    "recover": _recover,
}


def read_all(p: Path, out: Path) -> dict[str, tuple[str, Any]]:
    """reader -> ("ok", (digest, flagged)) | ("refused", message) | ("traceback", text)."""
    got: dict[str, tuple[str, Any]] = {}
    for name in READERS:
        try:
            got[name] = ("ok", _RUN[name](p, out))
        except DynswitchError as e:
            got[name] = ("refused", str(e))
        except Exception as e:  # noqa: BLE001 - counting tracebacks is the point
            got[name] = ("traceback", f"{type(e).__name__}: {e}")
    return got


def classify(original: dict[str, tuple[str, Any]], got: dict[str, tuple[str, Any]]) -> dict:
    """reader -> "exact" | "reported" | "silent" | "traceback" | "bad-line" (a refusal of
    more than one line)."""
    verdict = {}
    for name, (kind, value) in got.items():
        if kind == "traceback":
            verdict[name] = "traceback"
        elif kind == "refused":
            verdict[name] = "reported" if "\n" not in value else "bad-line"
        elif value[1]:
            verdict[name] = "reported"
        elif original[name][0] == "ok" and value[0] == original[name][1][0]:
            verdict[name] = "exact"
        else:
            verdict[name] = "silent"
    return verdict


def try_damage(
    buf: bytes, original: dict, originals: set[tuple], work: Path, name: str = "x.mcap"
) -> dict[str, str]:
    """Write the damaged bytes ``buf``, read them with every reader and classify each.
    A recovery that copies a message the original did not hold is a "bogus-copy"."""
    p = work / name
    p.write_bytes(buf)
    out = work / ("fixed-" + name)
    out.unlink(missing_ok=True)
    verdict = classify(original, read_all(p, out))
    if verdict["recover"] != "traceback" and out.exists() and not message_set(out) <= originals:
        verdict["recover"] = "bogus-copy"
    return verdict


def sample_positions(buf: bytes, rng: np.random.Generator) -> list[int]:
    """The suite's bounded sample (about 210 positions): the opcode and a length byte of
    every top-level record, every byte of the DataEnd, footer and closing magic, and samples
    of the metadata, of the indexes and statistics, and of anywhere at all."""
    layout = scan_layout(buf)
    out: set[int] = set()
    for pos, _, _ in layout:
        out.add(pos)
        out.add(pos + 1 + int(rng.integers(0, 8)))

    def sample(opcodes: tuple[int, ...], k: int) -> None:
        inside = [q for pos, op, end in layout if op in opcodes for q in range(pos + 9, end)]
        out.update(rng.choice(inside, min(k, len(inside)), replace=False).tolist())

    sample((0x0C,), 20)  # metadata: the configuration a figure is made from
    sample((0x07, 0x08, 0x0B, 0x0D, 0x0E), 40)  # indexes, statistics, summary offsets
    out.update(q for pos, op, end in layout if op in (0x0F, 0x02) for q in range(pos, end))
    out.update(range(len(buf) - 8, len(buf)))
    out.update(rng.integers(0, len(buf), 30).tolist())
    return sorted(out)


def scan_layout(buf: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, end) of each top-level record of a whole file, in order."""
    import struct

    pos, out = 8, []
    while pos + 9 <= len(buf) - 8:
        opcode, length = struct.unpack_from("<BQ", buf, pos)
        out.append((pos, opcode, pos + 9 + length))
        pos += 9 + length
    return out


def run(
    positions: Iterable[int],
    multi: int = 0,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Figures of one run: positions tried, per-reader verdict counts, the worst cases."""
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        src = make_recording(work / "whole.mcap")
        buf = src.read_bytes()
        original = read_all(src, work / "whole-fixed.mcap")
        assert all(k == "ok" and not v[1] for k, v in original.values()), original
        originals = message_set(src)
        counts: dict[str, Counter] = {r: Counter() for r in READERS}
        per_position = Counter()
        failures: list[tuple[str, str, str]] = []
        tried = 0

        def one(damaged: bytes, label: str) -> None:
            nonlocal tried
            v = try_damage(damaged, original, originals, work)
            tried += 1
            for r, k in v.items():
                counts[r][k] += 1
                if k not in ("exact", "reported") and len(failures) < 20:
                    failures.append((label, r, k))
            if any(k not in ("exact", "reported") for k in v.values()):
                per_position["failed"] += 1
            elif all(k == "exact" for k in v.values()):
                per_position["exact"] += 1
            else:
                per_position["reported"] += 1
            if progress is not None:
                progress(tried)

        for i in positions:
            b = bytearray(buf)
            b[i] ^= int(rng.integers(1, 256))
            one(bytes(b), f"byte {i}")
        for k in range(multi):
            b = bytearray(buf)
            if rng.random() < 0.5:
                for _ in range(int(rng.integers(2, 9))):
                    b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
            else:
                i, n = int(rng.integers(0, len(b))), int(rng.integers(2, 512))
                b[i : i + n] = rng.bytes(n)[: len(b[i : i + n])]
            one(bytes(b), f"multi {k}")
        bad = sum(
            n for r in READERS for k, n in counts[r].items() if k not in ("exact", "reported")
        )
        return {
            "file_bytes": len(buf),
            "tried": tried,
            "all_exact": per_position["exact"],
            "damage_reported": per_position["reported"],
            "per_reader": {r: dict(counts[r]) for r in READERS},
            "silent_losses": sum(counts[r]["silent"] + counts[r]["bogus-copy"] for r in READERS),
            "tracebacks": sum(counts[r]["traceback"] for r in READERS),
            "failures": bad,
            "first_failures": failures,
        }


def main(argv: list[str] | None = None) -> int:
    logging.disable(logging.WARNING)  # the readers' warnings, thousands of them
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--multi", type=int, default=0, help="random multi-byte damages to add")
    ap.add_argument("--every", type=int, default=1, help="try every Nth byte (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        size = len(make_recording(Path(d) / "x.mcap").read_bytes())
    t0 = time.monotonic()

    def progress(k: int) -> None:
        if not a.json and k % 1000 == 0:
            print(f"  {k} tried, {time.monotonic() - t0:.0f} s", file=sys.stderr)

    fig = run(range(0, size, a.every), multi=a.multi, seed=a.seed, progress=progress)
    fig["seconds"] = round(time.monotonic() - t0, 1)
    if a.json:
        print(json.dumps(fig, indent=2))
    else:
        print(f"file of {fig['file_bytes']} bytes; {fig['tried']} damaged copies tried")
        print(f"  every reader returned the original content exactly: {fig['all_exact']}")
        print(f"  damage reported by at least one reader: {fig['damage_reported']}")
        for r in READERS:
            print(f"  {r:12s} {fig['per_reader'][r]}")
        print(f"  silent losses: {fig['silent_losses']}, tracebacks: {fig['tracebacks']}")
        for f in fig["first_failures"]:
            print("  FAILED", *f)
        print(f"  {fig['seconds']} s")
    return 1 if fig["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
