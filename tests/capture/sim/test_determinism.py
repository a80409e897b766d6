"""The same seed gives the same recording whichever vector code numpy and the BLAS library
pick for the CPU they run on.

numpy chooses its loops for the CPU at run time (AVX2, AVX-512 ...) and some of them (its
power function, for one) do not round as the others do; OpenBLAS chooses its matrix kernel
likewise. The simulator once used both, so a machine with other vector units recorded other
bytes from the same seed, and after a few seconds another trajectory. Each run here records
in a fresh process told to use other code paths: numpy limited to its baseline, OpenBLAS to
a kernel for a CPU of 2004.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(
    platform.machine().lower() not in ("x86_64", "amd64"),
    reason="the code paths forced here are x86-64's",
)

RECORD = """
import sys
from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trials
from dynswitch.capture.sim.emg import EmgSynthConfig
from dynswitch.capture.sim.world import SimConfig
sim = SimConfig(emg=EmgSynthConfig(mains_rms_v=2e-5, fatigue=0.3))
record_sim_trials([RecordConfig(seed=7, trial=2, duration_s=20.0, sim=sim)], sys.argv[1])
"""


def _dispatched_features() -> str:
    """numpy's run-time dispatched CPU features this machine has (all of them disabled
    leaves numpy its baseline loops)."""
    try:
        from numpy._core import _multiarray_umath as umath
    except ImportError:  # numpy 1
        from numpy.core import _multiarray_umath as umath
    dispatch = getattr(umath, "__cpu_dispatch__", [])
    features = getattr(umath, "__cpu_features__", {})
    return " ".join(f for f in dispatch if features.get(f))


def _record(tmp_path, name: str, env: dict[str, str]) -> str:
    out = tmp_path / name
    subprocess.run(
        [sys.executable, "-c", RECORD, str(out)],
        env={**os.environ, **env},
        check=True,
        capture_output=True,
        timeout=600,
    )
    return hashlib.sha256((out / "trial-02.mcap").read_bytes()).hexdigest()


def test_a_recording_does_not_depend_on_the_cpus_vector_code(tmp_path):
    here = _record(tmp_path, "here", {})
    elsewhere = {"OPENBLAS_CORETYPE": "Prescott"}
    if features := _dispatched_features():
        elsewhere["NPY_DISABLE_CPU_FEATURES"] = features
    assert _record(tmp_path, "elsewhere", elsewhere) == here, elsewhere
