"""Learner state files: save, load, continue as if never stopped; mismatches refused."""

import numpy as np
import pytest
from reference.dense import rig_like_stream

from dynswitch.learn import Horde, LearnerConfig, LearnError, TileCoderConfig
from dynswitch.learn.state import describe

SMALL_TILES = TileCoderConfig(n_bins=4, n_tilings=3, arrays=((0, 1), (2, 3), (0, 4, 24)))


@pytest.mark.parametrize(
    "config",
    [
        LearnerConfig(tiles=SMALL_TILES),
        LearnerConfig(tiles=SMALL_TILES, algorithm="true_online", trace_decay="lambda"),
        LearnerConfig(tiles=SMALL_TILES, gamma=0.5, trace="accumulating", n_gvfs=8),
        LearnerConfig(),
    ],
    ids=["td", "true_online", "many_epochs", "paper"],
)
def test_save_load_continue_equals_never_stopping(tmp_path, config):
    S, R = rig_like_stream(4000, seed=11, n_cumulants=config.n_gvfs)
    never_stopped = Horde(config)
    expected = never_stopped.run(S, R)
    first = Horde(config)
    first.run(S[:2500], R[:2500])
    path = tmp_path / "learner.state"
    first.save(path)
    assert path.exists()  # the exact name, no suffix added
    loaded = Horde.load(path, config)
    assert loaded.n_steps == 2500
    np.testing.assert_array_equal(loaded.predictions, expected[2499])
    np.testing.assert_array_equal(loaded.run(S[2500:3000], R[2500:3000]), expected[2500:3000])
    rest = np.array([loaded.step(S[t], R[t]) for t in range(3000, 4000)])
    np.testing.assert_array_equal(rest, expected[3000:])
    np.testing.assert_array_equal(loaded.weights, never_stopped.weights)


def test_paper_state_file_is_small_and_describes_itself(tmp_path):
    S, R = rig_like_stream(1000, seed=1)
    horde = Horde()
    horde.run(S, R)
    horde.save(tmp_path / "s.npz")
    assert (tmp_path / "s.npz").stat().st_size < 5_000_000
    described = describe(tmp_path / "s.npz")
    assert described["n_steps"] == 1000
    assert LearnerConfig.from_dict(described["config"]) == LearnerConfig()


def test_mismatches_raise_one_line_errors(tmp_path):
    S, R = rig_like_stream(200, seed=2)
    horde = Horde(LearnerConfig(tiles=SMALL_TILES))
    horde.run(S, R)
    path = tmp_path / "s.npz"
    horde.save(path)
    with pytest.raises(LearnError, match="another configuration"):
        Horde.load(path, LearnerConfig(tiles=SMALL_TILES, gamma=0.9))

    def rewrite(**changes):
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        arrays.update(changes)
        for key in [k for k, v in changes.items() if v is None]:
            del arrays[key]
        bad = tmp_path / f"bad{len(list(tmp_path.iterdir()))}.npz"
        np.savez(bad, **arrays)
        return bad

    cases = [
        (rewrite(format_version=np.array(99)), "format"),
        (rewrite(p=np.zeros(3)), "'p'"),
        (rewrite(x=np.zeros(horde.n_active, dtype=np.int32)), "'x'"),
        (rewrite(frame=None), "missing"),
        (rewrite(extra=np.zeros(1)), "unexpected"),
        (rewrite(config_json=np.array("{")), "configuration"),
        (rewrite(config_json=np.array(LearnerConfig().to_json())), "'x'"),
        (rewrite(counters=np.array([7, 0, 1, 200])), "counters"),
        (rewrite(v_old=np.array([np.nan, 0, 0, 0])), "non-finite"),
        (rewrite(p=np.array([{}, 1, 2, 3], dtype=object)), "cannot read"),
    ]
    for bad, message in cases:
        with pytest.raises(LearnError, match=message) as info:
            Horde.load(bad)
        assert "\n" not in str(info.value)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(LearnError, match="not an .npz archive"):
        Horde.load(tmp_path / "junk.npz")
    with pytest.raises(LearnError, match="cannot read"):
        Horde.load(tmp_path / "missing.npz")


def test_copy_is_independent_and_continues_identically():
    S, R = rig_like_stream(2000, seed=4)
    horde = Horde(LearnerConfig(tiles=SMALL_TILES))
    horde.run(S[:1000], R[:1000])
    twin = horde.copy()
    np.testing.assert_array_equal(twin.run(S[1000:], R[1000:]), horde.run(S[1000:], R[1000:]))
    weights = twin.weights
    horde.run(S[:500], R[:500])
    np.testing.assert_array_equal(twin.weights, weights)


def test_a_file_that_is_not_an_npz_archive_is_refused_without_unpickling(tmp_path):
    import pickle

    from dynswitch.learn import Horde, LearnError

    p = tmp_path / "evil.npz"
    p.write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    with pytest.raises(LearnError, match="not an .npz archive"):
        Horde.load(p)
