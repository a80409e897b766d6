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


def fig4(summary: dict, path: Path) -> None:
    """Bars: cases whose next joint was ranked 1st, 2nd, 3rd under each order."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    names = [
        ("learned", "learned (dynamic)", "tab:blue"),
        ("expert", "expert fixed", "tab:red"),
        ("best_fixed", "best fixed (post hoc)", "tab:green"),
    ]
    x = np.arange(3)
    for k, (key, label, colour) in enumerate(names):
        counts = summary[key]["rank_counts"]
        ax.bar(x + (k - 1) * 0.27, counts, width=0.27, label=label, color=colour)
    ax.set_xticks(x, ["1st", "2nd", "3rd"])
    ax.set_xlabel("rank of the next joint moved")
    ax.set_ylabel("switching cases")
    ax.legend(frameon=False)
    ax.set_title("Fig. 4: next joint ranked at the end of each movement")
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
