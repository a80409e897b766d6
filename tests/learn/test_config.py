"""Learner configuration: paper defaults, derived values, JSON round trip, validation."""

import json

import pytest

from dynswitch.learn import Horde, LearnerConfig, LearnError, TileCoderConfig, make_learner


def test_paper_defaults():
    config = LearnerConfig()
    assert (config.gamma, config.lambda_, config.alpha) == (0.992, 0.999, None)
    assert (config.trace, config.trace_decay, config.algorithm) == (
        "replacing",
        "gamma_lambda",
        "td_lambda",
    )
    assert config.n_gvfs == 4 and config.tiles == TileCoderConfig.paper()
    assert config.step_size == 0.3 / 169
    assert config.decay == 0.992 * 0.999
    assert LearnerConfig(trace_decay="lambda").decay == 0.999
    assert isinstance(make_learner(), Horde)


def test_json_round_trip():
    config = LearnerConfig(
        gamma=0.9, lambda_=0.5, alpha=0.01, trace="accumulating", trace_decay="lambda",
        algorithm="true_online", n_gvfs=8, tiles=TileCoderConfig(n_bins=3, arrays=((0, 1),)),
    )  # fmt: skip
    assert LearnerConfig.from_json(config.to_json()) == config
    assert json.loads(config.to_json())["tiles"]["arrays"] == [[0, 1]]
    assert LearnerConfig.from_dict(LearnerConfig().to_dict()) == LearnerConfig()


@pytest.mark.parametrize(
    "bad",
    [
        dict(gamma=1.5),
        dict(lambda_=-0.1),
        dict(gamma=True),
        dict(alpha=0.0),
        dict(alpha=float("nan")),
        dict(trace="dutch"),
        dict(trace_decay="gamma"),
        dict(algorithm="gtd"),
        dict(n_gvfs=0),
        dict(tiles={}),
    ],
)
def test_invalid_values_raise(bad):
    with pytest.raises(LearnError):
        LearnerConfig(**bad)


def test_unknown_fields_raise():
    with pytest.raises(LearnError, match="unknown"):
        LearnerConfig.from_dict({"lambda": 0.9})
    with pytest.raises(LearnError, match="JSON"):
        LearnerConfig.from_json("{not json")
