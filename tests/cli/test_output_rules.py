"""The one rule for outputs, end to end through the command line: a command deletes only what
its manifest says it made, overwrites someone else's file only with --force, never writes
through a symlink or into a FIFO, refuses two outputs on one path before any work, leaves no
report that disagrees with its recordings when interrupted, reports a failed write in one
line with no temporary left, recomputes a damaged sweep cell, and takes its worker processes
down with it when it is killed."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest
from click.testing import CliRunner

from dynswitch import outputs
from dynswitch.analysis.experiments import sweep as sw
from dynswitch.cli import main

SPEC = """
[data]
recordings = "unused"
[base]
signals = ["hand_force", "emg1_mav", "emg2_mav", "elbow_control_state"]
[grid]
lambda_ = [0.9, 0.999]
[cv]
folds = 2
passes = 1
"""

WAIT_S = 120.0  # generous: the machine may be busy


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "dynswitch.cli", *args]


def _spec(where: Path, text: str = SPEC) -> Path:
    where.mkdir(parents=True, exist_ok=True)
    p = where / "spec.toml"
    p.write_text(text)
    return p


def _error_lines(output: str) -> list[str]:
    return [ln for ln in output.splitlines() if ln.startswith("Error:")]


def _temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.name.endswith((".partial", ".tmp"))]


@pytest.fixture(scope="module")
def population(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One simulated subject, two short trials."""
    root = tmp_path_factory.mktemp("pop")
    sw.simulate({"subjects": 1, "trials": 2, "seed": 2, "duration": 5.0}, root, jobs=1)
    return root


@pytest.fixture(scope="module")
def finished(population: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished sweep of SPEC over ``population`` (copied by the tests that change it)."""
    root = tmp_path_factory.mktemp("sweep")
    out = root / "out"
    r = CliRunner().invoke(
        main,
        ["sweep", str(_spec(root)), "--out", str(out), "--data", str(population), "--local"],
    )
    assert r.exit_code == 0, r.output
    return out


def _sweep(spec: Path, out: Path, population: Path, *extra: str):  # noqa: ANN202 - a Result
    args = ["sweep", str(spec), "--out", str(out), "--data", str(population), "--local"]
    return CliRunner().invoke(main, [*args, "--workers", "1", *extra])


# --- 1, 2: a sweep deletes only what it made, and overwrites others' files only with --force ---


def test_sweep_force_keeps_a_cells_folder_it_did_not_make(population, tmp_path):
    out = tmp_path / "op"
    (out / "cells").mkdir(parents=True)
    (out / "sweep.json").write_text("{}")
    (out / "cells" / "img.tif").write_text("x")
    r = _sweep(_spec(tmp_path), out, population, "--force")
    assert r.exit_code == 0, r.output
    assert (out / "cells" / "img.tif").read_text() == "x"
    assert pl.read_parquet(out / sw.TABLE).height == 2 * 2


def test_sweep_force_of_another_spec_deletes_its_own_cells_only(finished, population, tmp_path):
    out = tmp_path / "op"
    shutil.copytree(finished, out)
    old_cells = sorted(p.name for p in (out / "cells").iterdir())
    (out / "cells" / "notes.txt").write_text("mine")
    (out / "keep.md").write_text("mine too")
    other = _spec(tmp_path / "o", SPEC.replace("[0.9, 0.999]", "[0.95, 0.99]"))
    r = _sweep(other, out, population)
    assert r.exit_code == 1 and "another SPEC" in r.output
    r = _sweep(other, out, population, "--force")
    assert r.exit_code == 0, r.output
    now = sorted(p.name for p in (out / "cells").iterdir())
    assert "notes.txt" in now and (out / "keep.md").read_text() == "mine too"
    assert not set(old_cells) & set(now)  # the earlier sweep's cells, listed as ours, are gone
    assert len(now) == 1 + 2


def test_a_cell_left_unlisted_by_a_killed_sweep_is_listed_on_rerun(finished, population, tmp_path):
    """The cells are listed in the manifest in batches; a cell written by a sweep killed
    before its batch was listed is read back on the rerun, kept, and listed, so that a later
    --force deletes it like any other of the sweep's cells."""
    out = tmp_path / "op"
    shutil.copytree(finished, out)
    manifest = out / outputs.MANIFEST
    doc = json.loads(manifest.read_text())
    cells = sorted(f for f in doc["files"] if f.startswith("cells/"))
    assert len(cells) == 2
    doc["files"] = [f for f in doc["files"] if f != cells[0]]
    manifest.write_text(json.dumps(doc))
    r = _sweep(_spec(tmp_path), out, population)
    assert r.exit_code == 0 and "(2 were already)" in r.output, r.output
    assert cells[0] in json.loads(manifest.read_text())["files"]


@pytest.mark.parametrize("name", ["summary.md", sw.TABLE, "fig-lambda_.png"])
def test_sweep_refuses_a_file_it_did_not_make_without_force(population, tmp_path, name):
    out = tmp_path / "op"
    out.mkdir()
    (out / name).write_bytes(b"someone else's")
    r = _sweep(_spec(tmp_path), out, population)
    assert r.exit_code == 1
    assert _error_lines(r.output) == [f"Error: {out / name} exists; use --force to overwrite it"]
    assert (out / name).read_bytes() == b"someone else's"
    assert not (out / "cells").exists()
    r = _sweep(_spec(tmp_path), out, population, "--force")
    assert r.exit_code == 0, r.output
    assert (out / name).read_bytes() != b"someone else's"


# --- 9: a damaged cell is recomputed ---


@pytest.mark.parametrize("damage", ["truncated", "empty", "foreign", "not a table"])
def test_a_damaged_cell_is_recomputed_with_a_warning(
    finished, population, tmp_path, damage, caplog
):
    out = tmp_path / "op"
    shutil.copytree(finished, out)
    a, b = sorted((out / "cells").iterdir())
    whole = a.read_bytes()
    a.write_bytes(
        {
            "truncated": whole[: len(whole) // 2],
            "empty": b"",
            "foreign": b.read_bytes(),  # a whole cell, but another cell's rows
            "not a table": b"PAR1 but not parquet",
        }[damage]
    )
    r = _sweep(_spec(tmp_path), out, population)
    assert r.exit_code == 0, r.output
    # the command line shows it as "warning: ..." (the test's log handler holds it here)
    assert f"{a} is not a finished cell of this sweep; it is recomputed" in caplog.text
    assert "2 of 2 cells finished (1 were already)" in r.output
    assert a.read_bytes() == whole
    assert pl.read_parquet(out / sw.TABLE).equals(pl.read_parquet(finished / sw.TABLE))


# --- 8: a failed write is one line, with no temporary left ---


def _file_size_limit(limit: int):  # noqa: ANN202 - a preexec function
    def set_limit() -> None:
        # past the limit a write fails with EFBIG once SIGXFSZ is ignored, as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return set_limit


def test_sweep_on_a_full_disk_is_one_line_and_leaves_no_temporary(finished, population, tmp_path):
    out = tmp_path / "op"
    cmd = _cli("sweep", str(_spec(tmp_path)), "--out", str(out), "--data", str(population))
    r = subprocess.run(
        [*cmd, "--local", "--workers", "1"],
        capture_output=True,
        text=True,
        timeout=600,
        preexec_fn=_file_size_limit(10_000),  # a cell takes about 20 kB
    )
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    errors = _error_lines(r.stderr)
    assert len(errors) == 1 and errors[0].startswith(f"Error: cannot write {out / 'cells'}/")
    assert errors[0].endswith(".parquet: File too large")
    assert not _temporaries(out)


# --- 4: two outputs of one run on one path ---


@pytest.mark.parametrize("thresholds", ["0.1,0.1", "0.1,0.2,0.1001"])
def test_a_duplicate_sweep_threshold_is_refused_before_any_work(tmp_path, thresholds):
    out = tmp_path / "st"
    args = ["study", "--subjects", "1", "--trials", "1", "--familiarisation", "0"]
    args += ["--duration", "1", "--out", str(out), "--jobs", "1"]
    r = CliRunner().invoke(main, [*args, "--sweep-threshold", thresholds])
    assert r.exit_code == 1
    (line,) = _error_lines(r.output)
    assert line.startswith("Error: --sweep-threshold: 0.1")
    assert "given twice" in line or "are one level" in line
    assert not out.exists() or not list(out.rglob("*.mcap"))


def test_export_refuses_two_recordings_of_one_name(short_trial, tmp_path):
    (tmp_path / "b").mkdir()
    twin = tmp_path / "b" / short_trial.name
    shutil.copyfile(short_trial, twin)
    out = tmp_path / "tables"
    r = CliRunner().invoke(main, ["export", str(short_trial), str(twin), "--parquet", str(out)])
    assert r.exit_code == 1
    (line,) = _error_lines(r.output)
    assert "trial-01 is given twice" in line and "names" in line
    assert not out.exists() or not list(out.rglob("*.parquet"))


# --- 5, 6: never through a symlink, never into a FIFO ---


def test_export_force_never_writes_through_a_planted_symlinked_directory(short_trial, tmp_path):
    target = tmp_path / "elsewhere"
    target.mkdir()
    out = tmp_path / "tables"
    out.mkdir()
    (out / short_trial.stem).symlink_to(target, target_is_directory=True)
    r = CliRunner().invoke(main, ["export", str(short_trial), "--parquet", str(out), "--force"])
    assert r.exit_code == 1
    assert _error_lines(r.output) == [
        f"Error: {out / short_trial.stem} is a symlink; a command never writes through one, "
        "--force or not"
    ]
    assert list(target.iterdir()) == []


def test_export_force_never_replaces_a_planted_symlinked_table(short_trial, tmp_path):
    victim = tmp_path / "victim.parquet"
    victim.write_bytes(b"not ours")
    out = tmp_path / "tables"
    (out / short_trial.stem).mkdir(parents=True)
    (out / short_trial.stem / "signals.parquet").symlink_to(victim)
    r = CliRunner().invoke(main, ["export", str(short_trial), "--parquet", str(out), "--force"])
    assert r.exit_code == 1
    assert "signals.parquet is a symlink" in _error_lines(r.output)[0]
    assert victim.read_bytes() == b"not ours"


def test_record_force_over_a_fifo_is_refused_at_once(tmp_path):
    out = tmp_path / "rec"
    out.mkdir()
    os.mkfifo(out / "trial-02.mcap")
    args = ["record", "--trials", "2", "--duration", "1", "--jobs", "1", "--out", str(out)]
    # a blocked open would outlast the timeout; the refusal comes before any trial is recorded
    r = subprocess.run(_cli(*args, "--force"), capture_output=True, text=True, timeout=WAIT_S)
    assert r.returncode == 1, r.stderr
    assert _error_lines(r.stderr) == [
        f"Error: {out / 'trial-02.mcap'} is a FIFO; it is not written through or replaced, "
        "--force or not"
    ]
    assert not (out / "trial-01.mcap").exists()


# --- 3: an interrupted --force leaves no report that disagrees ---


def _snapshot(root: Path) -> dict[Path, tuple[int, int]]:
    return {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in root.rglob("*.mcap")}


def test_an_interrupted_study_force_leaves_no_earlier_report(tmp_path):
    out = tmp_path / "st"
    base = ["study", "--subjects", "1", "--familiarisation", "0", "--out", str(out)]
    r = CliRunner().invoke(
        main, [*base, "--trials", "1", "--duration", "2", "--seed", "1", "--jobs", "1"]
    )
    assert r.exit_code == 0, r.output
    assert (out / "report.json").exists()
    before = _snapshot(out)
    # the second study is long (20 whole trials): it is killed once a recording is replaced
    proc = subprocess.Popen(
        _cli(*base, "--trials", "5", "--seed", "2", "--jobs", "1", "--force"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and proc.poll() is None:
            now = _snapshot(out)
            if any(before.get(p) != v for p, v in now.items()):
                break
            time.sleep(0.02)
        proc.kill()
    finally:
        proc.wait(timeout=WAIT_S)
    assert proc.returncode == -signal.SIGKILL
    names = ("report.json", "report.md", "paired.png", "switching_time.png")
    assert [n for n in names if (out / n).exists()] == []


# --- 7: workers die with their parent ---


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (from the parent pid in /proc/*/stat)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in parents.items() if pp == p}
        found |= kids
        todo += list(kids)
    return found


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "args",
    [
        ["record", "--trials", "40", "--jobs", "2"],
        ["study", "--subjects", "2", "--trials", "3", "--jobs", "2"],
    ],
    ids=["record", "study"],
)
def test_kill_9_of_the_parent_takes_its_workers_down(tmp_path, args):
    proc = subprocess.Popen(
        _cli(*args, "--out", str(tmp_path / "out")),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        workers: set[int] = set()
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and proc.poll() is None:
            workers = _children(proc.pid)
            if len(workers) >= 2 and list((tmp_path / "out").rglob("*.mcap")):
                break
            time.sleep(0.02)
        assert len(workers) >= 2, "the workers never started"
        workers = _children(proc.pid) | workers
        proc.kill()
    finally:
        proc.wait(timeout=WAIT_S)
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    left = [w for w in workers if _alive(w)]
    for w in left:  # not to leave them running after a failure
        os.kill(w, signal.SIGKILL)
    assert left == []


def test_evaluate_force_that_stops_early_leaves_no_earlier_report(full_trials, tmp_path):
    """The earlier report is ours (the manifest says so): --force deletes it before any work,
    so a run that ends before writing its own leaves none that disagrees with the inputs."""
    out = tmp_path / "ev"
    args = ["evaluate", "--folds", "2", "--passes", "1", "--out", str(out)]
    r = CliRunner().invoke(main, [*args, *map(str, full_trials)])
    assert r.exit_code == 0, r.output
    assert (out / "report.json").exists() and (out / "fig5.rrd").exists()
    (out / "notes.txt").write_text("mine")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a recording")
    r = CliRunner().invoke(main, [*args, "--force", str(full_trials[0]), str(bad)])
    assert r.exit_code == 1
    assert _error_lines(r.output) == [f"Error: {bad}: not an MCAP file (bad magic bytes)"]
    left = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert left == ["notes.txt"]
