"""Shared fixtures: short simulated recordings made once per test session.

The tests mirror the package's folders (``tests/learn/`` tests ``learn/``, ``tests/cli/`` the
command line and the top-level modules). The test folders have no ``__init__.py``: the
repository root is itself the ``dynswitch`` package, so a test package would be named after
the checkout's folder (``main.tests...``). pytest's default import mode therefore puts each
test's folder, and this one, on ``sys.path``, and every test file's name must be unique across
the folders. The references (``tests/reference/``) and helpers (``tests/helpers/``) are
imported through this folder: ``from reference.dense import DenseHorde``,
``from helpers import ray_cluster``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trial


@pytest.fixture(scope="session", autouse=True)
def _rerun_analytics_off(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Every rerun process a test starts reads a configuration with usage analytics off
    (nothing a test runs may talk beyond this machine)."""
    home = tmp_path_factory.mktemp("xdg")
    os.environ["XDG_CONFIG_HOME"] = str(home)
    os.environ["XDG_DATA_HOME"] = str(home)
    exe = shutil.which("rerun") or shutil.which("rerun", path=str(Path(sys.executable).parent))
    if exe is not None:
        subprocess.run([exe, "analytics", "disable"], check=False, capture_output=True, timeout=60)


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
