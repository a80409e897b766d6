"""Do two versions of dynswitch give the same results? A check for changes that must not
change what the commands produce (a move of code between modules, a speed-up).

``capture OUT.json`` runs a fixed set of commands through the command line of the dynswitch
that ``python -m dynswitch.cli`` imports, in a temporary directory, and writes a digest of
everything they produced:

- the SHA-256 of every recording (``*.mcap``) and figure (``*.png``);
- every report (``report.json``, ``seeds.json``, the sweep's ``sweep.json``) with its
  ``timing`` section and every path inside the temporary directory taken out;
- the sweep's table (``results.parquet``) row by row, and its ``summary.md``.

``compare A.json B.json`` lists every difference and exits 1 if there is one, 0 otherwise.

    python tools/same_results.py capture before.json     # on the old checkout
    python tools/same_results.py capture after.json      # on the new one
    python tools/same_results.py compare before.json after.json

The commands: ``record`` (two trials, seed 7, and a population of two subjects),
``reproduce`` (seed 7, no sensitivity levels), ``study`` (3 subjects, 2 trials a block, seed
1, with a threshold sweep) and ``sweep`` on the README's smallest SPEC (in local processes).
They take about two minutes on a 2-core machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

SPEC = """\
[data]
simulate = { subjects = 3, trials = 4, seed = 1 }
[grid]
lambda_ = [0.9, 0.99, 0.999]
gamma = [0.98, 0.992]
[cv]
folds = 4
passes = 2
"""

COMMANDS: list[tuple[str, list[str]]] = [
    ("record", ["record", "--rig", "sim", "--trials", "2", "--seed", "7", "--out", "record"]),
    (
        "population",
        ["record", "--rig", "sim", "--subjects", "2", "--trials", "2", "--seed", "3",
         "--duration", "60", "--out", "population"],
    ),
    ("reproduce", ["reproduce", "--no-sensitivity", "--out", "reproduce"]),
    (
        "study",
        ["study", "--subjects", "3", "--trials", "2", "--familiarisation", "2", "--seed", "1",
         "--duration", "60", "--sweep-threshold", "0.1,0.2", "--out", "study"],
    ),
    ("sweep", ["sweep", "spec.toml", "--local", "--out", "sweep"]),
]  # fmt: skip
REPORTS = ("report.json", "seeds.json", "sweep.json")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _scrub(value: Any, root: str) -> Any:
    """``value`` without timings, and with paths under ``root`` made relative to it."""
    if isinstance(value, dict):
        return {k: _scrub(v, root) for k, v in value.items() if k != "timing"}
    if isinstance(value, list):
        return [_scrub(v, root) for v in value]
    if isinstance(value, str):
        return value.replace(root + os.sep, "").replace(root, ".")
    return value


def _table(path: Path) -> list[dict[str, Any]]:
    import polars as pl

    return pl.read_parquet(path).to_dicts()


def digest(root: Path) -> dict[str, Any]:
    """What the commands left in ``root``: hashes, scrubbed reports, the sweep's table."""
    out: dict[str, Any] = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if not p.is_file() or "/cells/" in f"/{rel}" or p.name.startswith("."):
            continue
        if p.suffix in (".mcap", ".png"):
            out[rel] = _sha256(p)
        elif p.name in REPORTS:
            out[rel] = _scrub(json.loads(p.read_text()), str(root))
        elif p.name == "results.parquet":
            out[rel] = _scrub(_table(p), str(root))
        elif p.name == "summary.md":
            out[rel] = p.read_text()
    return out


def capture(dest: Path) -> None:
    with tempfile.TemporaryDirectory(prefix="same-results-") as tmp:
        root = Path(tmp)
        (root / "spec.toml").write_text(SPEC)
        for name, args in COMMANDS:
            print(f"{name}: dynswitch {' '.join(args)}", file=sys.stderr)
            r = subprocess.run(
                [sys.executable, "-m", "dynswitch.cli", *args],
                cwd=root,
                capture_output=True,
                text=True,
            )
            if r.returncode != 0:
                sys.exit(f"{name} failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
        result = {"commands": [a for _, a in COMMANDS], "outputs": digest(root)}
    dest.write_text(json.dumps(result, indent=1, sort_keys=True, default=str) + "\n")
    print(f"{dest}: {len(result['outputs'])} outputs", file=sys.stderr)


def _diff(a: Any, b: Any, where: str, out: list[str]) -> None:
    if type(a) is not type(b):
        out.append(f"{where}: {a!r:.80} against {b!r:.80}")
    elif isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{where}/{k}: only in {'the second' if k in b else 'the first'}")
            else:
                _diff(a[k], b[k], f"{where}/{k}", out)
    elif isinstance(a, list):
        if len(a) != len(b):
            out.append(f"{where}: {len(a)} items against {len(b)}")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            _diff(x, y, f"{where}[{i}]", out)
    elif a != b:
        out.append(f"{where}: {a!r:.80} against {b!r:.80}")


def compare(a_path: Path, b_path: Path) -> int:
    a, b = json.loads(a_path.read_text()), json.loads(b_path.read_text())
    if a["commands"] != b["commands"]:
        print("the two digests ran different commands", file=sys.stderr)
        return 2
    diffs: list[str] = []
    _diff(a["outputs"], b["outputs"], "", diffs)
    for d in diffs[:200]:
        print(d)
    n = len(a["outputs"])
    print(f"{len(diffs)} differences in {n} outputs" if diffs else f"the same {n} outputs")
    return 1 if diffs else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="verb", required=True)
    c = sub.add_parser("capture", help="run the commands and write their digest")
    c.add_argument("out", type=Path)
    d = sub.add_parser("compare", help="list the differences of two digests")
    d.add_argument("a", type=Path)
    d.add_argument("b", type=Path)
    args = ap.parse_args()
    if args.verb == "capture":
        capture(args.out)
    else:
        sys.exit(compare(args.a, args.b))


if __name__ == "__main__":
    main()
