"""Every command's outputs under a full disk, a read-only or impossible path, a second
recorder, and options that cannot be meant: one line and exit 1, inputs never written over,
no temporaries left, files as readable as the umask says."""

from __future__ import annotations

import errno
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dynswitch.analysis.experiments.replay import replay_predictions
from dynswitch.capture import messages
from dynswitch.capture.config import RecordConfig
from dynswitch.capture.recorder import Recorder
from dynswitch.capture.session import open_recorder, record_sim_trial
from dynswitch.cli import main
from dynswitch.learn import Horde, LearnerConfig, TileCoderConfig
from dynswitch.replay.recording import load, load_predictions
from dynswitch.schemas import topics
from dynswitch.schemas.errors import RecordingError

SMALL = LearnerConfig(tiles=TileCoderConfig(n_bins=4, n_tilings=2))


# --- helpers --------------------------------------------------------------------------------


def run(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args])


def error_line(r, code: int = 1) -> str:
    """The one error line of a refused command (exit ``code``, no traceback)."""
    assert r.exit_code == code, r.output
    assert isinstance(r.exception, SystemExit), r.exception
    assert "Traceback" not in r.output
    errors = [line for line in r.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, r.output
    return errors[0]


def temporaries(d: Path) -> list[Path]:
    """Files a writer left behind under ``d`` (the hidden temporaries of every writer)."""
    return [
        p
        for p in Path(d).rglob(".*")
        if p.name.endswith((".partial", ".tmp", ".probe")) or ".partial" in p.name
    ]


def _mount(where: Path, options: str) -> Path:
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
        capture_output=True,
        text=True,
        check=False,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or 'not permitted'})")
    return where


def _umount(where: Path) -> None:
    subprocess.run(["umount", "-l", str(where)], capture_output=True, check=False)


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB file system of its own (a tmpfs: mounting needs root, as on CI)."""
    d = _mount(tmp_path / "disk", "size=2m")
    yield d
    _umount(d)


@pytest.fixture
def full_disk(small_disk):
    """The 2 MB file system with no byte free."""
    with open(small_disk / "filler", "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError as e:
            assert e.errno == errno.ENOSPC
    return small_disk


@pytest.fixture
def read_only(tmp_path):
    """A read-only file system (root ignores permission bits, not a read-only mount)."""
    d = _mount(tmp_path / "ro", "size=1m,ro")
    yield d
    _umount(d)


@pytest.fixture(scope="module")
def trials(tmp_path_factory) -> list[Path]:
    """Two short recordings of two sessions (seeds 3 and 4), both trial 1: the same name
    and the same log times."""
    paths = []
    for seed in (3, 4):
        p = tmp_path_factory.mktemp(f"s{seed}") / "trial-01.mcap"
        record_sim_trial(RecordConfig(seed=seed, trial=1, duration_s=12.0), p)
        paths.append(p)
    return paths


@pytest.fixture(scope="module")
def predictions(trials, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pred") / "predictions.mcap"
    replay_predictions([trials[0]], out, SMALL)
    return out


# --- 10: options that cannot be meant -------------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ["record", "--duration", "nan"],
        ["record", "--duration", "inf"],
        ["record", "--seed", "-1"],
        ["reproduce", "--seed", "-1"],
        ["record", "--first-trial", "998", "--trials", "3"],
        ["reproduce", "--trials", "3", "--folds", "4"],
    ],
    ids=[
        "record-duration-nan",
        "record-duration-inf",
        "record-seed-negative",
        "reproduce-seed",
        "record-trial-1000",
        "reproduce-more-folds-than-trials",
    ],
)
def test_impossible_record_options_are_refused_before_any_file(tmp_path, args):
    out = tmp_path / "out"
    r = run(*args, "--out", out)
    line = error_line(r, code=2)
    assert "Invalid value" in line and args[-2].split("/")[0] in line
    assert not out.exists()  # no 0-step file to block a rerun


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize("option", ["--start", "--end", "--rate"])
def test_replay_refuses_non_finite_times(trials, tmp_path, option, value):
    out = tmp_path / "p.mcap"
    line = error_line(run("replay", trials[0], "--out", out, option, value), code=2)
    assert option in line
    assert not out.exists()


def test_rig_check_refuses_nan_seconds():
    line = error_line(run("rig", "check", "--emg", "sim", "--seconds", "nan"), code=2)
    assert "--seconds" in line


@pytest.mark.parametrize("ids", ["-1,2,3,4", "1,2,3,256", "1,1,3,4", "1,2,3,4,5"])
def test_rig_check_refuses_servo_ids_the_bus_cannot_address(ids):
    line = error_line(run("rig", "check", "--servo-port", "emulated", "--ids", ids), code=2)
    assert "--ids" in line and "0-253" in line


@pytest.mark.parametrize("start", ["5000", "1e300", "12"])
def test_replay_start_beyond_the_end_is_refused_with_the_duration(trials, tmp_path, start):
    out = tmp_path / "p.mcap"
    line = error_line(run("replay", trials[0], "--out", out, "--start", start))
    assert str(trials[0]) in line and "12.00 s long" in line
    assert not out.exists() and not temporaries(tmp_path)


def test_replay_warns_when_a_window_holds_no_step(trials, tmp_path, caplog):
    out = tmp_path / "p.mcap"
    r = run("replay", trials[0], "--out", out, "--start", "1.005", "--end", "1.01")
    assert r.exit_code == 0, r.output
    assert f"{trials[0]}: no steps between --start 1.005 s and --end 1.01 s" in caplog.text


# --- 7: no command writes over its inputs ---------------------------------------------------


def _same_as(kind: str, target: Path, tmp_path: Path) -> Path:
    """``target`` itself, a hard link to it, or the same name through a symlinked folder."""
    if kind == "same":
        return target
    if kind == "hardlink":
        link = tmp_path / f"link-{target.name}"
        os.link(target, link)
        return link
    d = tmp_path / "through-a-link"
    d.symlink_to(target.parent, target_is_directory=True)
    return d / target.name


@pytest.mark.parametrize("kind", ["same", "hardlink", "symlinked-folder"])
def test_view_never_saves_over_its_recording_or_predictions(trials, predictions, tmp_path, kind):
    rec = tmp_path / "rec" / "trial-01.mcap"
    pred = tmp_path / "rec" / "predictions.mcap"
    rec.parent.mkdir()
    shutil.copy(trials[0], rec)
    shutil.copy(predictions, pred)
    before = rec.read_bytes(), pred.read_bytes()
    for target in (rec, pred):
        (tmp_path / target.stem).mkdir()
        save = _same_as(kind, target, tmp_path / target.stem)
        line = error_line(run("view", rec, pred, "--save", save, "--force"))
        assert "never writes over its inputs" in line and str(target.resolve()) in line
    assert (rec.read_bytes(), pred.read_bytes()) == before
    assert not temporaries(tmp_path)


def test_replay_recover_export_never_write_over_an_input(trials, tmp_path):
    rec = tmp_path / "trial-01.mcap"
    shutil.copy(trials[0], rec)
    data = rec.read_bytes()
    link = tmp_path / "link.mcap"
    os.link(rec, link)
    for args in (
        ["replay", rec, "--out", link, "--force"],
        ["recover", rec, link, "--force"],
    ):
        line = error_line(run(*args))
        assert "never writes over its inputs" in line
    # an input where export would put a table: DIR/signals/signals.parquet
    table = tmp_path / "pq" / "signals" / "signals.parquet"
    table.parent.mkdir(parents=True)
    shutil.copy(rec, table)
    line = error_line(run("export", table, "--parquet", tmp_path / "pq", "--force"))
    assert "never writes over its inputs" in line
    assert rec.read_bytes() == data and table.read_bytes() == data
    assert not temporaries(tmp_path)


# --- 6: full disk, read-only, impossible paths ----------------------------------------------


def _command(name: str, trials: list[Path], out: Path) -> list:
    if name == "record":
        return ["record", "--duration", "1", "--out", out]
    if name == "recover":
        return ["recover", trials[0], out / "fixed.mcap"]
    if name == "replay":
        return ["replay", trials[0], "--out", out / "p.mcap"]
    if name == "evaluate":
        return ["evaluate", *trials, "--folds", "2", "--passes", "1", "--out", out]
    if name == "export":
        return ["export", trials[0], "--parquet", out]
    return ["view", trials[0], "--save", out / "v.rrd"]


COMMANDS = ["record", "recover", "replay", "evaluate", "export", "view"]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("where", ["under-a-file", "symlink-loop", "read-only"])
def test_an_impossible_output_path_is_one_line(trials, tmp_path, request, command, where):
    if where == "under-a-file":
        (tmp_path / "file").write_text("a regular file")
        out, reason = tmp_path / "file" / "out", "Not a directory"
    elif where == "symlink-loop":
        (tmp_path / "loop").symlink_to(tmp_path / "loop")
        out, reason = tmp_path / "loop" / "out", "Too many levels of symbolic links"
    else:
        out, reason = request.getfixturevalue("read_only") / "out", "Read-only file system"
    before = [p.read_bytes() for p in trials]
    line = error_line(run(*_command(command, trials, out)))
    assert reason in line and str(tmp_path) in line
    assert [p.read_bytes() for p in trials] == before
    assert not temporaries(tmp_path)


@pytest.mark.parametrize("command", COMMANDS)
def test_a_full_disk_is_one_line_and_leaves_no_temporaries(trials, full_disk, command):
    before = [p.read_bytes() for p in trials]
    line = error_line(run(*_command(command, trials, full_disk / "out")))
    assert "No space left on device" in line and f"cannot write {full_disk / 'out'}" in line
    assert ".partial" not in line  # the file the user asked for, not a temporary
    assert [p.read_bytes() for p in trials] == before
    assert not temporaries(full_disk)


def test_a_live_view_saved_to_a_full_disk_is_one_line_and_the_recording_whole(small_disk, tmp_path):
    with open(small_disk / "filler", "wb") as f:
        f.write(b"\0" * (2048 - 64) * 1024)  # 64 KB left: less than a trial's view
    live = small_disk / "live.rrd"
    args = ["record", "--duration", "3", "--out", tmp_path / "rec", "--rerun", f"save:{live}"]
    # in a process of its own, bounded: rerun's file sink waited for ever on a full disk
    r = subprocess.run(
        [sys.executable, "-m", "dynswitch.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("Error:")]
    assert errors == [f"Error: rerun live view failed: cannot write {live}: {os.strerror(28)}"]
    assert load(tmp_path / "rec" / "trial-01.mcap").steps == 150  # the recording is whole


def test_a_recording_that_fills_the_disk_can_be_recovered(small_disk, tmp_path):
    out = small_disk / "rec"
    line = error_line(run("record", "--duration", "120", "--out", out))
    path = out / "trial-01.mcap"
    assert f"cannot write {path}: No space left on device" in line
    assert "dynswitch recover" in line
    assert not temporaries(small_disk)
    r = run("recover", path, tmp_path / "fixed.mcap")
    assert r.exit_code == 0, r.output
    trial = load(tmp_path / "fixed.mcap")
    assert trial.steps > 50 * 20  # well over 20 s of the trial reached the disk


# --- 8: one recorder per file ---------------------------------------------------------------


def _write_seconds(rec: Recorder, t0: int, seconds: int) -> None:
    for i in range(seconds * 50):
        t = t0 + i * topics.STEP_NS
        rec.write_bytes(
            topics.SIGNALS,
            messages.signals_bytes(i, np.full(32, 0.5), np.full(32, 0.5), np.zeros(4), True, 0),
            t,
            t,
        )


def test_a_second_recorder_onto_a_recording_in_progress_is_refused_even_with_force(tmp_path):
    path = tmp_path / "trial-01.mcap"
    first = Recorder(path, {"dynswitch": {"trial": "1"}}, topic_names=(topics.SIGNALS,))
    _write_seconds(first, 1_000_000_000, 3)
    line = error_line(run("record", "--duration", "1", "--out", tmp_path, "--force"))
    assert f"{path} is being recorded by another process" in line
    with pytest.raises(RecordingError, match="being recorded by another process"):
        Recorder(path, {}, force=True)
    _write_seconds(first, 4_000_000_000, 1)
    first.finish()
    assert sum(1 for _ in _signals(path)) == 4 * 50  # the first recording is whole
    assert not temporaries(tmp_path)
    # finished, it is an ordinary file: --force replaces it
    r = run("record", "--duration", "1", "--out", tmp_path, "--force")
    assert r.exit_code == 0, r.output


def _signals(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        yield from make_reader(f).iter_messages(topics=[topics.SIGNALS])


# --- 4: log times the recorder cannot write -------------------------------------------------


def test_a_log_time_far_from_the_last_does_not_hang_the_recorder(tmp_path):
    path = tmp_path / "t.mcap"
    code = f"""
from dynswitch.capture.recorder import Recorder
from dynswitch.schemas import topics
with Recorder({str(path)!r}, {{}}, topic_names=(topics.SIGNALS,)) as rec:
    for t in (0, 1, 2**62, 2**63 - 1):
        rec.write_bytes(topics.SIGNALS, b"", t, t)
print(rec.messages)
"""
    # a bound far above the second this takes: the old loop needs 2^62 / 1e9 turns
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["4"]
    assert [m.log_time for _, _, m in _signals(path)] == [0, 1, 2**62, 2**63 - 1]


@pytest.mark.parametrize("t", [-1, 2**63, 2**64])
def test_a_log_time_outside_the_format_is_refused(tmp_path, t):
    with Recorder(tmp_path / "t.mcap", {}, topic_names=(topics.SIGNALS,)) as rec:
        with pytest.raises(RecordingError, match=r"outside \[0, 2\^63\)"):
            rec.write_bytes(topics.SIGNALS, b"", t, 0)
        rec.write_bytes(topics.SIGNALS, b"", 5, 5)
    assert [m.log_time for _, _, m in _signals(tmp_path / "t.mcap")] == [5]


# --- 9: the umask decides who reads an output -----------------------------------------------


@pytest.fixture
def group_umask():
    old = os.umask(0o002)
    yield 0o664
    os.umask(old)


def test_every_output_honours_the_umask(trials, tmp_path, group_umask):
    r = run("replay", trials[0], "--out", tmp_path / "p.mcap")
    assert r.exit_code == 0, r.output
    r = run("export", trials[0], "--parquet", tmp_path / "pq", "--predictions", tmp_path / "p.mcap")
    assert r.exit_code == 0, r.output
    r = run("view", trials[0], "--save", tmp_path / "v.rrd")
    assert r.exit_code == 0, r.output
    r = run("evaluate", *trials, "--folds", "2", "--passes", "1", "--out", tmp_path / "ev")
    assert r.exit_code == 0, r.output
    r = run("recover", trials[0], tmp_path / "r.mcap")
    assert r.exit_code == 0, r.output
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(written) >= 1 + 6 + 1 + 6 + 1
    assert (tmp_path / "r.mcap") in written
    modes = {p.relative_to(tmp_path).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in written}
    assert modes == dict.fromkeys(modes, group_umask)


# --- 11: predictions belong to one recording, by content ------------------------------------


def test_export_refuses_another_trials_predictions_naming_both_files(trials, predictions, tmp_path):
    out = tmp_path / "pq"
    line = error_line(run("export", trials[1], "--parquet", out, "--predictions", predictions))
    assert f"{predictions} holds predictions for {trials[0]}, not for {trials[1]}" in line
    assert not out.exists() or not list(out.rglob("*.parquet"))
    r = run("export", trials[0], "--parquet", out, "--predictions", predictions)
    assert r.exit_code == 0, r.output
    assert (out / "trial-01" / "predictions.parquet").exists()


def test_view_refuses_predictions_recorded_on_another_rig_run(trials, tmp_path):
    rig_run = tmp_path / "other" / "trial-01.mcap"  # the same trial number and log times
    record_sim_trial(RecordConfig(seed=5, trial=1, duration_s=3.0), rig_run, learner=Horde(SMALL))
    assert load_predictions(rig_run).step.size > 0
    line = error_line(run("view", trials[0], rig_run, "--save", tmp_path / "v.rrd"))
    assert f"{rig_run} holds predictions for the recording it is part of ({rig_run})" in line
    assert f"not for {trials[0]}" in line
    assert not (tmp_path / "v.rrd").exists()


def test_evaluate_warns_about_a_recording_given_twice(trials, tmp_path, caplog):
    r = run("evaluate", trials[0], trials[0], "--folds", "2", "--passes", "1", "--out", tmp_path)
    assert r.exit_code == 0, r.output
    assert f"{trials[0]} and {trials[0]} are the same file" in caplog.text


def test_replay_names_its_sources_in_full(trials, tmp_path, monkeypatch):
    monkeypatch.chdir(trials[0].parent)
    replay_predictions([Path(trials[0].name)], tmp_path / "p.mcap", SMALL)
    meta = load_predictions(tmp_path / "p.mcap").metadata
    (source,) = json.loads(meta["sources"]["json"])
    assert source["path"] == str(trials[0])


# --- 12: fsync at every chunk at real time, on every rig path -------------------------------


@pytest.mark.parametrize("rig", ["sim", "mtt"])
def test_real_time_recording_fsyncs_every_chunk(tmp_path, rig):
    # the configuration every rig path builds: realtime, the default fsync interval
    config = RecordConfig(rig=rig, realtime=True)
    rec = open_recorder(config, tmp_path / "t.mcap", {}, False, False, None)
    _write_seconds(rec, 1_000_000_000, 5)
    rec.finish()
    chunks = sum(1 for _ in _chunk_indexes(tmp_path / "t.mcap"))
    assert chunks == 5
    assert rec.fsyncs == chunks  # 4 chunks closed while recording, the last one at finish


def test_the_emulated_rig_path_records_fsync_at_every_chunk(tmp_path):
    r = run(
        "record", "--servo-port", "emulated", "--realtime", "--duration", "0.5", "--out", tmp_path
    )
    assert r.exit_code == 0, r.output
    config = json.loads(load(tmp_path / "trial-01.mcap").metadata["config"]["json"])
    assert config["realtime"] is True and config["fsync_interval_s"] == 0.0


def _chunk_indexes(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        yield from make_reader(f).get_summary().chunk_indexes
