"""Tile coder: the paper's counts, the documented layout, clipping, NaN, batch = step."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference.dense import rig_like_stream

from dynswitch.learn import LearnError, TileCoder, TileCoderConfig


def reference_encode(config: TileCoderConfig, s: np.ndarray) -> np.ndarray:
    """The module docstring's definition, in plain Python."""
    rng = np.random.default_rng(config.seed)
    max_dims = max(len(a) for a in config.arrays)
    offsets = rng.uniform(0.0, 1.0, size=(len(config.arrays), config.n_tilings, max_dims))
    out, base = [], 0
    for k, array in enumerate(config.arrays):
        size = config.n_bins ** len(array)
        for t in range(config.n_tilings):
            index = base + t * size
            for a, column in enumerate(array):
                v = min(max(float(s[column]), 0.0), 1.0)
                c = min(int(np.floor(v * config.n_bins + offsets[k, t, a])), config.n_bins - 1)
                index += c * config.n_bins**a
            out.append(index)
        base += config.n_tilings * size
    if config.bias:
        out.append(base)
    return np.array(out)


def test_paper_configuration_counts():
    coder = TileCoder(TileCoderConfig.paper())
    assert coder.n_features == 28 * 6 * 6**5 + 1 == 1_306_369
    assert coder.n_active == 169
    assert coder.config.arrays[0] == (0, 1, 2, 3, 4) and coder.config.arrays[27] == (0, 1, 2, 3, 31)
    S, _ = rig_like_stream(500, seed=2)
    X = coder.encode_batch(S)
    assert X.shape == (500, 169) and X.dtype == np.int64
    assert (X[:, -1] == coder.n_features - 1).all()  # the bias
    assert all(len(set(row)) == 169 for row in X)
    assert X.min() >= 0 and X.max() < coder.n_features


def test_encode_follows_the_documented_layout():
    config = TileCoderConfig()
    coder = TileCoder(config)
    rng = np.random.default_rng(0)
    for s in [rng.random(32), np.zeros(32), np.ones(32), rng.normal(0.5, 1.0, 32)]:
        np.testing.assert_array_equal(coder.encode(s), reference_encode(config, s))


def test_batch_equals_step():
    coder = TileCoder()
    S = np.random.default_rng(1).uniform(-0.2, 1.2, (300, 32))
    X = coder.encode_batch(S)
    for t in range(300):
        np.testing.assert_array_equal(coder.encode(S[t]), X[t])


def test_clipping_and_edges():
    coder = TileCoder()
    s = np.random.default_rng(3).uniform(-2.0, 3.0, 32)
    s[:3] = [np.inf, -np.inf, 1.0]
    np.testing.assert_array_equal(coder.encode(s), coder.encode(np.clip(s, 0.0, 1.0)))
    top = coder.encode(np.ones(32))
    # all tiles of the top corner: per-axis tile n_bins - 1 in every tiling
    per_tiling = 6**5
    corner = sum((6 - 1) * 6**a for a in range(5))
    expected = [k * 6 * per_tiling + t * per_tiling + corner for k in range(28) for t in range(6)]
    np.testing.assert_array_equal(top[:-1], expected)
    np.testing.assert_array_equal(coder.encode(np.zeros(32))[:-1] % per_tiling, 0)


def test_nan_raises():
    coder = TileCoder()
    s = np.full(32, 0.5)
    s[7] = np.nan
    with pytest.raises(LearnError, match="NaN"):
        coder.encode(s)
    S = np.full((4, 32), 0.5)
    S[2, 30] = np.nan
    with pytest.raises(LearnError, match="observation 2"):
        coder.encode_batch(S)
    with pytest.raises(LearnError, match="shape"):
        coder.encode(np.zeros(31))
    with pytest.raises(LearnError, match="shape"):
        coder.encode_batch(np.zeros((3, 33)))


def test_seed_fixes_the_offsets():
    a, b, c = TileCoder(), TileCoder(TileCoderConfig(seed=0)), TileCoder(TileCoderConfig(seed=1))
    np.testing.assert_array_equal(a.offsets, b.offsets)
    assert not np.array_equal(a.offsets, c.offsets)
    assert a.offsets.min() >= 0.0 and a.offsets.max() < 1.0


def test_config_json_round_trip_and_validation():
    config = TileCoderConfig(n_bins=3, n_tilings=2, arrays=((0, 5), (1,)), bias=False, seed=9)
    assert TileCoderConfig.from_json(config.to_json()) == config
    assert TileCoderConfig.from_dict(TileCoderConfig().to_dict()) == TileCoderConfig.paper()
    for bad in [
        dict(n_bins=0),
        dict(arrays=((0, 0),)),
        dict(arrays=((32,),)),
        dict(arrays=((),)),
        dict(arrays=(), bias=False),
        dict(n_tilings=1.5),
        dict(arrays=(tuple(range(8)),), n_bins=2**10),
    ]:
        with pytest.raises(LearnError):
            TileCoderConfig(**bad)
    with pytest.raises(LearnError, match="unknown"):
        TileCoderConfig.from_dict({"bins": 6})


@settings(max_examples=40, deadline=None)
@given(
    n_bins=st.integers(1, 7),
    n_tilings=st.integers(1, 4),
    arrays=st.lists(
        st.lists(st.integers(0, 31), min_size=1, max_size=4, unique=True).map(tuple),
        min_size=1,
        max_size=5,
    ).map(tuple),
    bias=st.booleans(),
    seed=st.integers(0, 2**31),
    data=st.data(),
)
def test_property_any_configuration(n_bins, n_tilings, arrays, bias, seed, data):
    config = TileCoderConfig(
        n_bins=n_bins, n_tilings=n_tilings, arrays=arrays, bias=bias, seed=seed
    )
    coder = TileCoder(config)
    T = data.draw(st.integers(1, 30))
    S = np.random.default_rng(seed).uniform(-0.5, 1.5, (T, 32))
    X = coder.encode_batch(S)
    assert X.shape == (T, config.n_active)
    assert X.min() >= 0 and X.max() < config.n_features
    for t in range(T):
        assert len(set(X[t])) == config.n_active
        np.testing.assert_array_equal(coder.encode(S[t]), X[t])
        np.testing.assert_array_equal(X[t], reference_encode(config, S[t]))
