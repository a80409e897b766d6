"""Shared fixtures: short simulated recordings made once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trial


@pytest.fixture(scope="session")
def short_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 40 s simulated trial (seed 3), enough for several balls and switching cases."""
    path = tmp_path_factory.mktemp("rec") / "trial-01.mcap"
    record_sim_trial(RecordConfig(seed=3, trial=1, duration_s=40.0), path)
    return path


@pytest.fixture(scope="session")
def full_trials(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two complete simulated trials (seed 11), all five balls each."""
    d = tmp_path_factory.mktemp("full")
    paths = []
    for t in (1, 2):
        p = d / f"trial-{t:02d}.mcap"
        record_sim_trial(RecordConfig(seed=11, trial=t), p)
        paths.append(p)
    return paths
