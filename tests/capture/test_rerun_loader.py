"""Our recordings open in rerun's own MCAP loader, every signal a decoded column."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dynswitch.replay.recording import load
from dynswitch.schemas import catalogue

rr_chunk = pytest.importorskip("rerun.chunk")


def _signals_rows(stream):
    rows = []
    for ch in stream:
        if ch.entity_path == "/rig/signals" and "message_log_time" in ch.timeline_names:
            col = ch.to_record_batch().column("dynswitch.v1.Signals:message")
            for cell in col.to_pylist():
                rows.extend(cell)
    return rows


def test_rerun_mcap_loader_decodes_all_32_named_signals(short_trial):
    rows = _signals_rows(rr_chunk.McapReader(short_trial).stream())
    trial = load(short_trial)
    assert len(rows) == trial.steps
    for name in catalogue.SIGNAL_NAMES:
        assert name in rows[0]["raw"] and name in rows[0]["normalised"]
    norm = np.array([[r["normalised"][n] for n in catalogue.SIGNAL_NAMES] for r in rows])
    assert norm.min() >= 0.0 and norm.max() <= 1.0
    assert np.array_equal(norm, trial.signals)


def test_rerun_mcap_convert_command(short_trial, tmp_path):
    exe = shutil.which("rerun") or shutil.which("rerun", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("the rerun command is not on PATH")
    out = tmp_path / "t.rrd"
    subprocess.run(
        [exe, "mcap", "convert", str(short_trial), "-o", str(out)],
        check=True,
        capture_output=True,
        timeout=120,
    )
    rows = _signals_rows(rr_chunk.RrdReader(out).stream())
    assert len(rows) == load(short_trial).steps
