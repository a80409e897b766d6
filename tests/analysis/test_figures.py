"""The paper's figures as drawn: what each shows, read from the matplotlib figure."""

from __future__ import annotations

import numpy as np
import pytest

from dynswitch.analysis import figures
from dynswitch.schemas.catalogue import JOINTS

pytest.importorskip("matplotlib")


def _summary() -> dict:
    return {
        "learned": {
            "switching_cases": 396,
            "rank_counts": [322, 44, 30],
            "first_rank_pct": 81.313131,
            "first_rank_pct_ci95": [79.26, 83.63],
        },
        "expert": {
            "switching_cases": 390,
            "rank_counts": [173, 96, 121],
            "first_rank_pct": 44.358974,
            "first_rank_pct_ci95": [40.6, 46.9],
        },
    }


def _texts(fig) -> list[str]:  # noqa: ANN001
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def test_fig4_puts_each_rank_share_on_its_bar_and_n_per_order():
    fig = figures.draw_fig4(_summary())
    (ax,) = fig.axes
    texts = _texts(fig)
    # shares of 1st, 2nd and 3rd, in percent, on the segments
    for share in ("81.3%", "11.1%", "7.6%", "44.4%", "24.6%", "31.0%"):
        assert share in texts
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert any("n = 396" in s and "learned" in s for s in labels)
    assert any("n = 390" in s and "expert" in s for s in labels)
    # each order's three segments fill the bar: 100% of its cases
    widths: dict[float, float] = {}
    for p in ax.patches:
        y = round(p.get_y(), 6)
        widths[y] = widths.get(y, 0.0) + p.get_width()
    assert sorted(widths.values()) == pytest.approx([100.0, 100.0])


def test_fig5_names_its_quantity_and_has_a_legend():
    rng = np.random.default_rng(1)
    T = 400
    activity = np.zeros((T, 4))
    activity[50:90, JOINTS.index("elbow")] = 1.0
    preds = 0.2 * rng.random((T, 4))
    fig = figures.draw_fig5(activity, preds, [(40, JOINTS.index("elbow"))], length=T)
    assert "p_j (1 - gamma)" in fig.get_supylabel()
    (legend,) = fig.legends
    entries = " | ".join(t.get_text() for t in legend.get_texts())
    assert "prediction p_j (1 - gamma)" in entries
    assert "activity r_j" in entries
    assert "decision point" in entries
    # the panels are scaled to the predictions (max < 0.2): not 0..1
    for ax in fig.axes:
        lo, hi = ax.get_ylim()
        assert hi == pytest.approx(1.08 * 0.2)
    elbow = fig.axes[0]
    (shade,) = elbow.collections
    assert np.max(shade.get_paths()[0].vertices[:, 1]) == pytest.approx(0.2)


def test_fig7_keeps_every_marker_inside_and_shows_the_folds():
    mean = [0.0498, 0.0472, 0.0459, 0.0453, 0.0450]
    folds = [[m + d for m in mean] for d in (-0.006, -0.002, 0.0, 0.003, 0.005)]
    fig = figures.draw_fig7(mean, folds)
    (ax,) = fig.axes
    lo, hi = ax.get_ylim()
    for line in ax.lines:
        y = np.asarray(line.get_ydata(), dtype=float)
        assert y.max() < hi * 0.95  # a marker's radius below the top, not cut by it
    fold_lines = [ln for ln in ax.lines if ln.get_label() != "mean over the folds"]
    assert len(fold_lines) == len(folds)
    (band,) = ax.collections  # the range over the folds
    v = band.get_paths()[0].vertices
    assert v[:, 1].min() == pytest.approx(min(min(f) for f in folds))
    assert v[:, 1].max() == pytest.approx(max(max(f) for f in folds))
    assert "folds" in " ".join(t.get_text() for t in ax.get_legend().get_texts())
