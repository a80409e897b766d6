"""The paper's figures from an evaluation: Fig. 4 (ranks), Fig. 5 (predictions against
activity on a held-out trial) and Fig. 7 (error by pass). matplotlib, no screen needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..schemas.catalogue import JOINTS

COLOURS = {"elbow": "tab:blue", "shoulder": "tab:green", "wrist": "tab:red", "hand": "black"}


def _plt():  # noqa: ANN202 - matplotlib is imported only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.hashsalt"] = "dynswitch"
    return plt


ROW_LABELS = {
    "learned": "learned (learning on)",
    "learned_frozen": "learned, frozen on test",
    "expert": "expert fixed",
    "best_fixed": "best fixed (post hoc)",
    "baseline_current_joint": "baseline: current joint",
    "baseline_current_held": "baseline: current + held",
    "baseline_previous_current": "baseline: previous + current",
    "baseline_knn": "baseline: 5-NN on signals",
}
ROW_COLOURS = {
    "learned": "tab:blue",
    "learned_frozen": "tab:cyan",
    "expert": "tab:red",
    "best_fixed": "tab:green",
}


def fig4(summary: dict, path: Path) -> None:
    """Horizontal bars: share of cases whose next joint each order ranked first, with the
    bootstrap 95% interval as whiskers and the number of cases in each label."""
    plt = _plt()
    keys = [k for k in ROW_LABELS if k in summary]
    fig, ax = plt.subplots(figsize=(7, 0.42 * len(keys) + 1.3), dpi=120)
    y = np.arange(len(keys))[::-1]
    for yi, key in zip(y, keys, strict=True):
        row = summary[key]
        v = row["first_rank_pct"] or 0.0
        colour = ROW_COLOURS.get(key, "tab:gray")
        ax.barh(yi, v, height=0.65, color=colour)
        lo_hi = row.get("first_rank_pct_ci95")
        if lo_hi is not None:
            ax.errorbar(
                v, yi, xerr=[[v - lo_hi[0]], [lo_hi[1] - v]], fmt="none", ecolor="black", capsize=3
            )
        ax.text(min(v, 100) + 1.0, yi + 0.22, f"{v:.1f}%", fontsize=7, va="center")
    labels = [f"{ROW_LABELS[k]} (n={summary[k]['switching_cases']})" for k in keys]
    ax.set_yticks(y, labels, fontsize=8)
    ax.set_xlim(0, 105)
    ax.set_xlabel("next joint ranked first, % of switching cases (95% CI over trials)")
    ax.set_title("Fig. 4: next joint ranked first at the end of each movement", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)


def sensitivity(levels: list[dict], path: Path) -> None:
    """Ranked-first share and E[T] (with 95% CIs) of the learned order, the best baseline and
    the expert order against the simulated user's variability.

    ``levels``: one dict per level with ``variability`` and ``rows`` (row name -> a summary
    row, as in report.json) and ``best_baseline`` (the row name of that level's best)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=120)
    x = np.array([lv["variability"] for lv in levels], dtype=float)
    series = [
        ("learned", "learned", "tab:blue", -0.03),
        ("best_baseline", "best baseline (of each level)", "tab:orange", 0.0),
        ("expert", "expert fixed", "tab:red", 0.03),
    ]
    for ax, stat, label in (
        (axes[0], "first_rank_pct", "next joint ranked first (%)"),
        (axes[1], "expected_transition_s", "expected transition time E[T] (s)"),
    ):
        for key, name, colour, dx in series:
            rows = [
                lv["rows"][lv["best_baseline"] if key == "best_baseline" else key] for lv in levels
            ]
            v = np.array([r[stat] for r in rows], dtype=float)
            ci = [r.get(f"{stat}_ci95") or [r[stat], r[stat]] for r in rows]
            err = np.array(
                [
                    [vi - c[0] for vi, c in zip(v, ci, strict=True)],
                    [c[1] - vi for vi, c in zip(v, ci, strict=True)],
                ]
            )
            ax.errorbar(x + dx, v, yerr=err, fmt="o-", color=colour, capsize=3, label=name)
        ax.set_xticks(x)
        ax.set_xlabel("user variability (0 regular, 1 default subject)")
        ax.set_ylabel(label)
    axes[0].legend(frameon=False, fontsize=8)
    fig.suptitle("Sensitivity: learned order, best baseline and expert order", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)


def fig5(
    activity: np.ndarray,
    normalised_predictions: np.ndarray,
    decisions: list[tuple[int, int]],
    path: Path,
    start: int = 0,
    length: int = 1500,
    title: str = "",
) -> None:
    """Filled activity r_j and the time-normalised predictions p_j (1 - gamma), per joint.

    ``decisions`` are (step, joint ranked first) at the end of each movement; arrows mark
    the dominant prediction there.
    """
    plt = _plt()
    stop = min(start + length, activity.shape[0])
    t = np.arange(start, stop)
    fig, axes = plt.subplots(4, 1, figsize=(10, 6.4), dpi=110, sharex=True)
    order = ["elbow", "shoulder", "wrist", "hand"]
    for ax, name in zip(axes, order, strict=True):
        j = JOINTS.index(name)
        c = COLOURS[name]
        ax.fill_between(t, activity[start:stop, j], step="mid", color=c, alpha=0.18, lw=0)
        ax.plot(t, normalised_predictions[start:stop, j], color=c, lw=1.3)
        for step, first in decisions:
            if start <= step < stop and first == j:
                y = normalised_predictions[step, j]
                ax.annotate(
                    "",
                    xy=(step, y),
                    xytext=(step, y + 0.35),
                    arrowprops={"arrowstyle": "->", "color": c},
                )
        ax.set_ylim(-0.05, 1.1)
        ax.set_ylabel(name)
    axes[-1].set_xlabel("time step (20 ms)")
    axes[0].set_title(title or "Fig. 5: predictions (lines) against joint activity (filled)")
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)


def fig7(error_by_pass: list[float], path: Path) -> None:
    """Mean absolute normalised error on the test trials after each pass."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=120)
    passes = np.arange(1, len(error_by_pass) + 1)
    ax.plot(passes, error_by_pass, "o-", color="tab:blue")
    ax.set_xticks(passes)
    ax.set_xlabel("passes over the training trials")
    ax.set_ylabel("mean |normalised error|")
    ax.set_title("Fig. 7: prediction error by pass")
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)
