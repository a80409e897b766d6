"""The switching metric on hand-built activity whose answers are worked out by hand."""

import numpy as np
import pytest

from dynswitch.analysis import switching as sw
from dynswitch.analysis.returns import mean_abs_normalised_error, true_returns

S, E, W, H = range(4)


def activity(spans, T=60):
    """(T, 4) activity with each (joint, start, stop) span set to 1 (stop exclusive)."""
    a = np.zeros((T, 4))
    for j, s, e in spans:
        a[s:e, j] = 1.0
    return a


def test_movements_merge_short_gaps_only():
    a = activity([(E, 2, 6), (E, 8, 10), (E, 20, 25), (H, 30, 33)])
    moves = sw.movements(a, merge_steps=5)
    # the 2-step gap (6, 7) merges; the 10-step gap does not
    assert moves == [sw.Movement(E, 2, 9), sw.Movement(E, 20, 24), sw.Movement(H, 30, 32)]
    assert sw.movements(a, merge_steps=0)[0] == sw.Movement(E, 2, 5)


def test_switching_cases_skip_repeats_of_the_same_joint():
    a = activity([(S, 0, 5), (E, 10, 15), (E, 30, 35), (W, 40, 42), (H, 50, 55)])
    cases = sw.switching_cases(sw.movements(a))
    assert cases == [
        sw.SwitchingCase(S, E, 4),
        sw.SwitchingCase(E, W, 34),
        sw.SwitchingCase(W, H, 41),
    ]


def test_fixed_rank_is_the_forward_distance_in_the_cycle():
    expert = (E, W, H, S)
    assert sw.fixed_rank(expert, E, W) == 1
    assert sw.fixed_rank(expert, E, H) == 2
    assert sw.fixed_rank(expert, E, S) == 3
    assert sw.fixed_rank(expert, S, E) == 1  # wraps around
    assert sw.fixed_rank(expert, H, W) == 3


def test_expected_transition_time_is_the_papers_arithmetic():
    costs = (1.09, 1.75, 2.21)
    # all first: the one-press cost
    assert sw.expected_transition_s([10, 0, 0], costs) == pytest.approx(1.09)
    # 70 / 23 / 7 (the paper's learned order): 0.763 + 0.4025 + 0.1547 = 1.3202, the paper's 1.32
    assert sw.expected_transition_s([70, 23, 7], costs) == pytest.approx(1.3202)
    assert sw.total_transition_s([2, 1, 1], costs) == pytest.approx(2 * 1.09 + 1.75 + 2.21)
    assert np.isnan(sw.expected_transition_s([0, 0, 0], costs))


def test_best_fixed_order_is_found_over_all_six_cycles():
    # a user who always goes S -> H -> W -> E -> S: that cycle costs one press per case
    cycle = [S, H, W, E]
    cases = [sw.SwitchingCase(cycle[k % 4], cycle[(k + 1) % 4], k) for k in range(12)]
    order, hist = sw.best_fixed_order(cases)
    assert hist.tolist() == [12, 0, 0]
    assert order == (0, 3, 2, 1)  # S, H, W, E written from the shoulder
    assert len(sw.cyclic_orders()) == 6
    # the expert order (E, W, H, S) walks that cycle backwards: three presses each time
    assert [sw.fixed_rank((E, W, H, S), c.current, c.next) for c in cases] == [3] * 12


def test_best_fixed_order_trades_off_cases():
    # 3 x (E -> W) and 1 x (W -> E): any order with W after E wins the three
    cases = [sw.SwitchingCase(E, W, 0)] * 3 + [sw.SwitchingCase(W, E, 1)]
    order, hist = sw.best_fixed_order(cases)
    assert sw.fixed_rank(order, E, W) == 1
    assert hist[0] == 3 and hist.sum() == 4


def test_order_rank_reads_the_learned_order():
    assert sw.order_rank((W, H, S, E), W) == 1
    assert sw.order_rank((W, H, S, E), S) == 3


def test_true_returns_by_hand():
    r = np.zeros((6, 1))
    r[3] = 1.0
    g = true_returns(r, 0.5)
    # G_t = r_{t+1} + 0.5 r_{t+2} + ...: G_2 = 1, G_1 = 0.5, G_0 = 0.25, G_3.. = 0
    assert g[:, 0].tolist() == [0.25, 0.5, 1.0, 0.0, 0.0, 0.0]


def test_normalised_error_scales_by_one_minus_gamma():
    p = np.ones((10, 2))
    g = np.zeros((10, 2))
    assert mean_abs_normalised_error(p, g, 0.9, tail_steps=0) == pytest.approx(0.1)
    assert mean_abs_normalised_error(p, g, 0.9, tail_steps=4) == pytest.approx(0.1)


def test_text_table_aligns_left_then_right():
    from dynswitch.analysis.report import text_table

    rows = [("order", "cases", "1st %"), ("learned", "396", "81.3"), ("expert", "40", "4.7")]
    assert text_table(rows) == [
        "order    cases  1st %",
        "learned    396   81.3",
        "expert      40    4.7",
    ]
    assert text_table(rows, left=2)[1] == "learned  396     81.3"
