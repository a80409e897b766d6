"""The README's pictures: the rerun view of a trial, one screenshot per tab, and the
report's Fig. 4, 5 and 7, written into a folder (docs/).

    dynswitch reproduce --out repro/ --no-sensitivity
    python tools/screenshots.py repro/ docs/ [--force]

The trial is Fig. 5's: ``REPRO/data/trial-01.mcap``, held out as in the first fold of the
evaluation (a fresh learner of the paper's configuration learns 5 passes over trials 02-10,
then predicts trial 01 with learning on). Each tab is written as its own view with that tab
open and the viewer's panels collapsed, rendered under Xvfb with Mesa's Vulkan driver
(``dynswitch.analysis.views.render``), scaled to 1800 pixels wide and reduced to 128 colours.

Writes ``view_switching.png``, ``view_emg.png``, ``view_servos.png`` and copies
``fig4.png``, ``fig5.png``, ``fig7.png`` from ``REPRO/report/``; refuses to overwrite any of
them without ``--force``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from dynswitch.analysis.experiments.replay import replay_predictions
from dynswitch.analysis.views import render
from dynswitch.analysis.views import trial as views
from dynswitch.learn import LearnerConfig

TABS = {
    "switching": "view_switching.png",
    "EMG": "view_emg.png",
    "servos and force": "view_servos.png",
}
FIGURES = ("fig4.png", "fig5.png", "fig7.png")
PASSES = 5


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("repro", type=Path, help="a folder written by `dynswitch reproduce --out`")
    ap.add_argument("out", type=Path, help="folder for the pictures (docs/)")
    ap.add_argument("--force", action="store_true", help="overwrite existing pictures")
    a = ap.parse_args()
    data = a.repro / "data"
    trials = sorted(data.glob("trial-*.mcap"))
    if len(trials) < 2 or trials[0].name != "trial-01.mcap":
        print(f"Error: {data} holds no trial-01.mcap and others to learn from", file=sys.stderr)
        return 1
    figures = [a.repro / "report" / f for f in FIGURES]
    for f in figures:
        if not f.exists():
            print(f"Error: {f} is missing; run dynswitch reproduce first", file=sys.stderr)
            return 1
    outputs = [a.out / n for n in TABS.values()] + [a.out / f for f in FIGURES]
    existing = [str(p) for p in outputs if p.exists()]
    if existing and not a.force:
        print(f"Error: {existing[0]} exists; use --force to overwrite", file=sys.stderr)
        return 1
    why = render.missing()
    if why is not None:
        print(f"Error: cannot render the viewer here: {why}", file=sys.stderr)
        return 1
    a.out.mkdir(parents=True, exist_ok=True)
    held_out, train = trials[0], trials[1:]
    with tempfile.TemporaryDirectory(prefix="dynswitch-shots-") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        config = LearnerConfig()
        horde = replay_predictions(train, work / "train.mcap", config, passes=PASSES)
        pred = work / "predictions.mcap"
        replay_predictions([held_out], pred, config, initial=horde)
        print(f"learned {PASSES} passes over {len(train)} trials, predicted {held_out.name}")
        with render.Xvfb() as x:
            assert x.display is not None
            for tab, name in TABS.items():
                rrd = work / f"{name}.rrd"
                views.view_files(held_out, pred, f"save:{rrd}", tab=tab, collapse_panels=True)
                shot = render.screenshot(rrd, work / name, x.display)
                out = render.shrink(shot, a.out / name)
                print(f"{out}: tab {tab!r}, {out.stat().st_size / 1024:.0f} kB")
    for f in figures:
        shutil.copyfile(f, a.out / f.name)
        print(f"{a.out / f.name}: copied from {f}")
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
