"""Writing an evaluation: report.json (every figure), figures and report.md."""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__, outputs
from ..schemas.errors import RecordingError

PAPER = {
    "switching_cases": 386,
    "learned_first_rank_pct": 70.0,
    "expected_transition_s": {"learned": 1.32, "expert": 1.57, "best_fixed": 1.55},
    "saving_vs_best_fixed_min": 1.49,
    "saving_vs_best_fixed_pct_of_transition_time": 14.3,
    "saving_vs_expert_pct_of_transition_time": 16.0,
}
"""Sec. V of Pilarski et al. (2012), for comparison in every report."""

REPORT_FILES = ("report.json", "report.md", "fig4.png", "fig5.png", "fig7.png", "fig5.rrd")


def versions() -> dict[str, str]:
    import numba

    return {
        "dynswitch": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
    }


def check_outputs(out_dir: Path, force: bool, names: tuple[str, ...] = REPORT_FILES) -> None:
    """Refuse to overwrite any of ``names`` in ``out_dir`` unless ``force``."""
    if out_dir.exists() and not out_dir.is_dir():
        raise RecordingError(f"{out_dir} exists and is not a directory")
    if not force:
        for n in names:
            if (out_dir / n).exists():
                raise RecordingError(f"{out_dir / n} exists; use --force to overwrite it")


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (readable as the
    umask allows; see :mod:`dynswitch.outputs`)."""
    outputs.write_atomic(path, data)


def headline_table(report: dict[str, Any]) -> str:
    """The learned vs expert vs best fixed table, beside the paper's figures (plain text)."""
    s = report["summary"]
    paper_t = PAPER["expected_transition_s"]
    rows = [
        ("order", "cases", "1st %", "2nd %", "3rd %", "E[t] s", "paper E[t] s"),
    ]
    for key, label in (("learned", "learned"), ("expert", "expert"), ("best_fixed", "best fixed")):
        b = s[key]
        n = b["switching_cases"] or 1
        c = b["rank_counts"]
        rows.append(
            (
                label
                + (f" ({','.join(j[0].upper() for j in b['order'])})" if "order" in b else ""),
                str(b["switching_cases"]),
                f"{100 * c[0] / n:.1f}",
                f"{100 * c[1] / n:.1f}",
                f"{100 * c[2] / n:.1f}",
                f"{b['expected_transition_s']:.3f}" if b["expected_transition_s"] else "-",
                f"{paper_t[key]:.2f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [
        "  ".join(
            v.ljust(w) if i == 0 else v.rjust(w)
            for i, (v, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in rows
    ]
    sv = report["savings"]
    lines.append("")
    lines.append(
        f"saving vs best fixed: {sv['vs_best_fixed']['minutes']:.2f} min "
        f"({sv['vs_best_fixed']['pct_of_total_time']:.1f}% of total time, "
        f"{sv['vs_best_fixed']['pct_of_transition_time']:.1f}% of transition time; "
        f"paper 1.49 min, 7.2%, 14.3%)"
    )
    lines.append(
        f"saving vs expert:     {sv['vs_expert']['minutes']:.2f} min "
        f"({sv['vs_expert']['pct_of_transition_time']:.1f}% of transition time; "
        "paper 1.67 min, 16.0%)"
    )
    lines.append(
        f"learned order ranked the next joint first in {s['learned']['first_rank_pct']:.1f}% "
        f"of {s['learned']['switching_cases']} cases (paper: 70% of 386)"
    )
    return "\n".join(lines)


def _initials(order: list[str]) -> str:
    return ",".join(j[0].upper() for j in order)


def _decay_text(learner: dict[str, Any]) -> str:
    if learner["trace_decay"] == "gamma_lambda":
        return "gamma * lambda, standard TD(lambda)"
    return "lambda alone, as Algorithm 1 is printed"


def markdown(report: dict[str, Any]) -> str:
    cfg = report["config"]
    ev = cfg["evaluation"]
    lines = [
        "# dynswitch evaluation",
        "",
        f"{report['experiment']['test_trials']} test trials, {ev['folds']} folds, "
        f"{ev['passes']} passes over the training trials, test trials replayed with learning "
        f"{'on (as on the rig)' if ev['test_learning'] else 'frozen'}. "
        f"Trace decay: {cfg['learner']['trace_decay']} ({_decay_text(cfg['learner'])}), "
        f"{cfg['learner']['algorithm']}, {cfg['learner']['trace']} traces.",
        "",
        "```",
        headline_table(report),
        "```",
        "",
        "![Fig. 4](fig4.png)",
        "",
        "![Fig. 5](fig5.png)",
        "",
        "![Fig. 7](fig7.png)",
        "",
        "Mean absolute normalised error by pass: "
        + ", ".join(f"{e:.4f}" for e in report["error_by_pass"]),
        "",
        f"dynswitch {report['versions']['dynswitch']}, numpy {report['versions']['numpy']}, "
        f"numba {report['versions']['numba']}, Python {report['versions']['python']}.",
        "",
    ]
    return "\n".join(lines)


def dumps(report: dict[str, Any]) -> bytes:
    return (json.dumps(report, indent=2, sort_keys=True) + "\n").encode()
