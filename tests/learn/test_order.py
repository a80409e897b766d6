"""Dynamic switching order: by |prediction|, selected joint last, ties to the lower index."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dynswitch.learn import NO_JOINT, LearnError, normalised, switching_order, switching_orders


def test_examples():
    assert switching_order(np.array([0.1, -0.9, 0.5, 0.2]), 3) == (1, 2, 0, 3)
    assert switching_order(np.array([0.1, -0.9, 0.5, 0.2]), 1) == (2, 3, 0, 1)
    assert switching_order(np.array([0.3, 0.3, -0.3, 0.0]), 0) == (1, 2, 3, 0)
    assert switching_order(np.zeros(4), 2) == (0, 1, 3, 2)
    assert switching_order(np.array([0.0, 0.2, 0.1, 0.0]), NO_JOINT) == (1, 2, 0, 3)


def test_vectorised_equals_per_step():
    rng = np.random.default_rng(0)
    P = np.round(rng.normal(size=(500, 4)), 1)  # rounding makes ties common
    selected = rng.integers(-1, 4, 500)
    orders = switching_orders(P, selected)
    assert orders.shape == (500, 4) and orders.dtype == np.int64
    for t in range(500):
        assert tuple(orders[t]) == switching_order(P[t], int(selected[t]))


def test_bad_inputs():
    with pytest.raises(LearnError):
        switching_order(np.array([0.1, np.nan, 0.0, 0.0]), 0)
    with pytest.raises(LearnError):
        switching_order(np.zeros(4), 4)
    with pytest.raises(LearnError):
        switching_orders(np.zeros((3, 4)), np.zeros(2, dtype=int))
    with pytest.raises(LearnError):
        switching_orders(np.zeros((3, 4)), np.zeros(3))


def test_normalised():
    np.testing.assert_allclose(normalised(np.array([125.0, 0.0]), 0.992), [1.0, 0.0])


@given(
    p=arrays(np.float64, 4, elements=st.sampled_from([0.0, 0.5, -0.5, 1.0, -2.0, 3.25])),
    selected=st.integers(-1, 3),
)
def test_property_order(p, selected):
    order = switching_order(p, selected)
    assert sorted(order) == [0, 1, 2, 3]
    ranked = [j for j in order if j != selected]
    if selected != NO_JOINT:
        assert order[-1] == selected
    for a, b in zip(ranked, ranked[1:], strict=False):
        assert abs(p[a]) > abs(p[b]) or (abs(p[a]) == abs(p[b]) and a < b)
