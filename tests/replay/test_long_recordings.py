"""The readers' bounds follow the file: every trial `record` accepts (up to 86,400 s) is read.

A 3000 s trial (110 MB) is recorded and read through the CLI; the bounds are checked against
what a 24 h trial's file would hold, extrapolated from a measured shorter recording.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trial
from dynswitch.cli import main
from dynswitch.replay.recording import load, max_decoded_bytes
from dynswitch.replay.scan import max_chunks, max_content_bytes, max_messages

LONGEST_TRIAL_S = 86_400
"""The longest --duration `record` accepts."""


def _array_bytes(obj: object) -> int:
    """Bytes of every numpy array a loaded trial holds (one level of dataclasses deep)."""
    total = 0
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, np.ndarray):
            total += value.nbytes
        elif dataclasses.is_dataclass(value):
            total += _array_bytes(value)
    return total


def _figures(path) -> tuple[int, int, int, int]:
    """(file bytes, uncompressed chunk bytes, chunks, messages) of a recording, from its
    summary as the recorder wrote it."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    content = sum(c.uncompressed_size for c in summary.chunk_indexes)
    return (
        path.stat().st_size,
        content,
        len(summary.chunk_indexes),
        summary.statistics.message_count,
    )


def test_the_bounds_admit_the_longest_trial_record_accepts(tmp_path):
    # two measured recordings give what one more second of rig time costs, whatever the
    # file's fixed part; a 24 h trial is that, 86,400 times over
    measured = {}
    for seconds in (30, 90):
        p = tmp_path / f"trial-{seconds}.mcap"
        record_sim_trial(RecordConfig(seed=3, trial=1, duration_s=float(seconds)), p)
        measured[seconds] = (*_figures(p), _array_bytes(load(p)))
    per_s = [(b - a) / 60 for a, b in zip(measured[30], measured[90], strict=True)]
    size, content, chunks, messages, decoded = (
        int(x + r * (LONGEST_TRIAL_S - 90)) for x, r in zip(measured[90], per_s, strict=True)
    )
    assert size > 3_000_000_000  # about 37 kB a second
    assert content <= max_content_bytes(size)
    assert decoded <= max_decoded_bytes(size)
    assert chunks <= max_chunks(size)
    assert messages <= max_messages(size)


def test_the_bounds_still_refuse_a_file_claiming_far_more_than_its_size():
    # the bounds grow with the file, by a ratio well above a recording's (2.5x content,
    # 1.8x arrays) and far below a bomb's (1000x and more)
    for size in (1 << 20, 100 << 20, 3 << 30):
        assert max_content_bytes(size) < 7 * size + (32 << 20)
        assert max_decoded_bytes(size) < 4 * size + (16 << 20)


@pytest.mark.slow
def test_a_50_minute_recording_is_read_by_info_and_replay(tmp_path):
    runner = CliRunner()
    r = runner.invoke(
        main, ["record", "--rig", "sim", "--duration", "3000", "--no-learn", "--out", str(tmp_path)]
    )
    assert r.exit_code == 0, r.output
    p = tmp_path / "trial-01.mcap"
    assert p.stat().st_size > 100_000_000
    r = runner.invoke(main, ["info", str(p)])
    assert r.exit_code == 0, r.output
    assert "150000 msgs" in r.output and "damaged" not in r.output.lower()
    out = tmp_path / "predictions.mcap"
    r = runner.invoke(main, ["replay", str(p), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "predictions for 1 recording" in r.output
