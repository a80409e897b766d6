"""Progress on stderr: a bar with done/total and elapsed time on a terminal, one line per
stage otherwise, and the same stdout either way."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
from pathlib import Path

import pytest

import dynswitch

ROOT = Path(dynswitch.__file__).resolve().parent


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT.parent), *filter(None, [env.get("PYTHONPATH")])])
    env["COLUMNS"] = "120"
    return env


def _record_args(out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "dynswitch.cli",
        "record",
        "--trials",
        "2",
        "--seed",
        "4",
        "--duration",
        "3",
        "--jobs",
        "1",
        "--out",
        str(out),
    ]


def _run_with_terminal_stderr(args: list[str]) -> tuple[int, str, str]:
    """Run ``args`` with stderr on a pseudo-terminal; returns (status, stdout, stderr)."""
    master, slave = pty.openpty()
    try:
        proc = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, env=_env()
        )
    finally:
        os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    stdout = proc.stdout.read().decode()
    proc.stdout.close()
    status = proc.wait(timeout=600)
    return status, stdout, b"".join(chunks).decode(errors="replace")


def test_not_a_terminal_one_line_per_stage_and_no_bar(tmp_path):
    res = subprocess.run(
        _record_args(tmp_path / "d"), capture_output=True, text=True, env=_env(), timeout=600
    )
    assert res.returncode == 0, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.startswith("recording")]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("recording: 2 of 2 trials in ")
    assert lines[0].endswith(" s")
    assert "\r" not in res.stderr and "\x1b" not in res.stderr and "#" not in res.stderr


def test_terminal_bar_shows_done_of_total_and_elapsed_and_stdout_is_unchanged(tmp_path):
    status, stdout, stderr = _run_with_terminal_stderr(_record_args(tmp_path / "tty"))
    assert status == 0, stderr
    assert "recording" in stderr
    assert "2/2" in stderr  # done of total
    assert "1/2" in stderr
    assert "elapsed 0:" in stderr
    assert "100%" in stderr
    # what scripts read is the same whether stderr is a terminal or not
    plain = subprocess.run(
        _record_args(tmp_path / "pipe"), capture_output=True, text=True, env=_env(), timeout=600
    )
    assert plain.returncode == 0, plain.stderr
    assert stdout.replace(str(tmp_path / "tty"), "D") == plain.stdout.replace(
        str(tmp_path / "pipe"), "D"
    )
    assert stdout.count("trial-0") == 2


def test_stage_counts_what_was_done_when_work_stops_early(capsys):
    from dynswitch import progress

    with pytest.raises(RuntimeError), progress.stage("replaying", 3, "recording") as bar:
        bar.update(1)
        raise RuntimeError("stopped")
    err = capsys.readouterr().err
    assert err.startswith("replaying: 1 of 3 recordings in ")
    with progress.stage("replaying", 1, "recording") as bar:
        bar.update(1)
    assert capsys.readouterr().err.startswith("replaying: 1 of 1 recording in ")


def test_evaluate_reports_folds_done(tmp_path, full_trials):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "dynswitch.cli",
            "evaluate",
            *map(str, full_trials),
            "--passes",
            "1",
            "--jobs",
            "1",
            "--out",
            str(tmp_path / "rep"),
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    assert "cross-validating: 2 of 2 folds in " in res.stderr
