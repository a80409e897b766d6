"""Context-only baselines and bootstrap intervals on hand-made cases with known answers."""

import numpy as np
import pytest

from dynswitch.analysis import baselines as bl
from dynswitch.analysis import confidence as ci
from dynswitch.analysis import switching as sw
from dynswitch.schemas.catalogue import JOINTS, N_SIGNALS

S, E, W, H = (JOINTS.index(j) for j in ("shoulder", "elbow", "wrist", "hand"))


def _ctx(rows, signals=None):
    """rows of (current, next, held, previous)."""
    a = np.array(rows, dtype=np.int64).reshape(-1, 4)
    n = a.shape[0]
    return bl.CaseContexts(
        current=a[:, 0],
        next=a[:, 1],
        held=a[:, 2].astype(bool),
        previous=a[:, 3],
        signals=np.zeros((n, N_SIGNALS)) if signals is None else np.asarray(signals, float),
    )


def _orders(train, test, name):
    return [tuple(int(j) for j in o) for o in bl.predict(train, test)[name]]


def test_current_joint_ranks_by_training_counts_then_expert_order():
    # after the elbow: hand 3 times, shoulder once, wrist never
    train = _ctx([(E, H, 0, -1)] * 3 + [(E, S, 0, -1)])
    test = _ctx([(E, S, 0, -1), (E, W, 0, -1)])
    assert _orders(train, test, "baseline_current_joint") == [(H, S, W)] * 2
    r = bl.ranks(train, test)["baseline_current_joint"]
    assert list(r) == [2, 3]
    # a current joint never seen in training: the expert order walked from it
    # (expert cyclic order elbow, wrist, hand, shoulder: after the wrist come hand, shoulder, elbow)
    unseen = _ctx([(W, E, 0, -1)])
    assert _orders(train, unseen, "baseline_current_joint") == [(H, S, E)]
    assert list(bl.ranks(train, unseen)["baseline_current_joint"]) == [3]


def test_ties_fall_back_to_the_expert_order():
    # hand and shoulder once each after the elbow: the expert order (wrist, hand, shoulder)
    # breaks the tie between them, and wrist (never seen) comes last
    train = _ctx([(E, H, 0, -1), (E, S, 0, -1)])
    assert _orders(train, _ctx([(E, W, 0, -1)]), "baseline_current_joint") == [(H, S, W)]


def test_held_context_and_its_fallback_to_the_current_joint():
    train = _ctx(
        [(E, S, 1, -1)] * 2  # holding a ball, the elbow is followed by the shoulder
        + [(E, H, 0, -1)] * 3  # empty-handed, by the hand
        + [(S, E, 1, -1)]  # the shoulder only ever seen holding a ball
    )
    test = _ctx([(E, S, 1, -1), (E, H, 0, -1), (S, H, 0, -1)])
    o = _orders(train, test, "baseline_current_held")
    assert o[0][0] == S and o[1][0] == H
    # (shoulder, empty) unseen: the current-joint table (elbow after the shoulder), then expert
    assert o[2] == (E, W, H)
    assert list(bl.ranks(train, test)["baseline_current_held"]) == [1, 1, 3]
    # the current joint alone cannot tell the first two apart
    assert list(bl.ranks(train, test)["baseline_current_joint"][:2]) == [2, 1]


def test_previous_current_context_and_first_case_of_a_trial():
    train = _ctx(
        [(E, W, 0, S)] * 2  # shoulder then elbow: wrist next
        + [(E, H, 0, W)] * 3  # wrist then elbow: hand next
        + [(E, S, 0, -1)]  # a trial's first case, elbow: shoulder next
    )
    test = _ctx([(E, W, 0, S), (E, H, 0, W), (E, S, 0, -1), (E, W, 0, H)])
    r = bl.ranks(train, test)["baseline_previous_current"]
    assert list(r[:3]) == [1, 1, 1]
    # (hand, elbow) unseen: the current-joint table, hand 3, wrist 2, shoulder 1
    assert _orders(train, test, "baseline_previous_current")[3] == (H, W, S)
    assert r[3] == 2


def test_contexts_from_a_trial_take_the_decision_step():
    raw = np.zeros((10, N_SIGNALS))
    raw[4, bl.HAND_FORCE] = 0.2  # a ball squeezed at step 4 only
    sig = np.arange(10 * N_SIGNALS, dtype=float).reshape(10, N_SIGNALS)
    cases = [sw.SwitchingCase(E, S, 2), sw.SwitchingCase(S, H, 4), sw.SwitchingCase(H, E, 7)]
    c = bl.contexts(raw, sig, cases)
    assert list(c.held) == [False, True, False]
    assert list(c.previous) == [bl.NO_PREVIOUS, E, S]
    assert np.array_equal(c.signals, sig[[2, 4, 7]])
    assert list(c.next) == [S, H, E]


def test_knn_votes_of_the_nearest_signals():
    rng = np.random.default_rng(0)
    # two clusters of training cases after the elbow: near 0 the hand came next, near 1 the wrist
    near0 = rng.uniform(0.0, 0.1, (6, N_SIGNALS))
    near1 = rng.uniform(0.9, 1.0, (6, N_SIGNALS))
    train = _ctx([(E, H, 0, -1)] * 6 + [(E, W, 0, -1)] * 6, np.vstack([near0, near1]))
    test = _ctx([(E, H, 0, -1), (E, W, 0, -1)], np.full((2, N_SIGNALS), [[0.05], [0.95]]))
    votes = bl.knn_votes(train, test)
    assert list(votes[0]) == [0, 0, 0, 5] and list(votes[1]) == [0, 0, 5, 0]
    assert list(bl.ranks(train, test)["baseline_knn"]) == [1, 1]
    # the current-joint table alone ranks hand and wrist equally (6 each): expert order
    assert list(bl.ranks(train, test)["baseline_current_joint"]) == [2, 1]


def test_knn_over_hundreds_of_cases_is_deterministic():
    rng = np.random.default_rng(1)
    rows = [
        (c, (c + 1 + rng.integers(3)) % 4, rng.integers(2), -1) for c in rng.integers(4, size=400)
    ]
    train = _ctx(rows[:340], rng.uniform(size=(340, N_SIGNALS)))
    test = _ctx(rows[340:], rng.uniform(size=(60, N_SIGNALS)))
    a = bl.ranks(train, test)
    b = bl.ranks(train, test)
    for name in bl.BASELINES:
        assert np.array_equal(a[name], b[name])
        assert set(np.unique(a[name])) <= {1, 2, 3}


def test_bootstrap_contains_the_estimate_narrows_with_trials_and_repeats():
    # trials alternate between a good one (16 of 20 cases ranked first) and a poor one (8 of 20)
    def study(n_trials):
        per_trial = [
            [1] * 16 + [2] * 4 if t % 2 == 0 else [1] * 8 + [3] * 12 for t in range(n_trials)
        ]
        ranks = np.array(per_trial).ravel()
        trial = np.repeat(np.arange(n_trials), 20)
        h = ci.trial_histograms(ranks, trial, n_trials)
        b = ci.bootstrap({"x": h}, sw.SWITCH_COST_S, 2000, seed=0)["x"]
        return ci.interval(b["first_rank_pct"]), ci.interval(b["expected_transition_s"]), b

    for n in (4, 64):
        first, expected, _ = study(n)
        assert first[0] < 60.0 < first[1]
        point = 0.6 * 1.09 + 0.1 * 1.75 + 0.3 * 2.21  # E[T] of the pooled cases
        assert expected[0] < point < expected[1]
    w4 = study(4)[0][1] - study(4)[0][0]
    w64 = study(64)[0][1] - study(64)[0][0]
    assert w64 < 0.5 * w4  # sixteen times the trials: about a quarter of the width
    # the same inputs and seed give the same intervals; another seed other resamples
    assert study(4)[1] == study(4)[1]
    a = ci.bootstrap(
        {"x": ci.trial_histograms(np.array([1, 3]), np.array([0, 1]), 2)}, sw.SWITCH_COST_S, 50, 1
    )
    b = ci.bootstrap(
        {"x": ci.trial_histograms(np.array([1, 3]), np.array([0, 1]), 2)}, sw.SWITCH_COST_S, 50, 2
    )
    assert not np.array_equal(a["x"]["first_rank_pct"], b["x"]["first_rank_pct"])


def test_expected_transition_of_resamples_matches_the_metric():
    h = np.array([[3, 1, 0], [0, 2, 2]])
    first, expected = ci.statistics(h, sw.SWITCH_COST_S)
    assert first[0] == pytest.approx(75.0)
    assert expected[1] == pytest.approx(sw.expected_transition_s(h[1]))
