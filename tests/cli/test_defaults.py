"""Defaults that fit a newcomer's first hour: evaluate's folds follow the trials, a subject's
learner state is carried on, info shows the configuration, counts read in English."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

import dynswitch
from dynswitch.cli import main
from dynswitch.learn import Horde

ROOT = Path(dynswitch.__file__).resolve().parent


@pytest.fixture()
def runner():
    return CliRunner()


def test_evaluate_folds_default_to_one_per_trial(runner, tmp_path, full_trials):
    out = tmp_path / "rep"
    r = runner.invoke(
        main, ["evaluate", *map(str, full_trials), "--passes", "1", "--jobs", "1", "--out", out]
    )
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["config"]["evaluation"]["folds"] == 2
    assert sorted(t for f in rep["folds"] for t in f["test"]) == ["trial-01.mcap", "trial-02.mcap"]


def test_evaluate_default_folds_stop_at_ten(runner, tmp_path, full_trials):
    # 12 copies of two trials (warned about): at most 10 folds unless asked
    d = tmp_path / "many"
    d.mkdir()
    for k in range(12):
        (d / f"trial-{k + 1:02d}.mcap").write_bytes(full_trials[k % 2].read_bytes())
    r = runner.invoke(main, ["evaluate", str(d), "--passes", "1", "--out", tmp_path / "rep"])
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["config"]["evaluation"]["folds"] == 10


def test_evaluate_help_says_the_default(runner):
    r = runner.invoke(main, ["evaluate", "--help"])
    assert "one per trial, at most 10" in " ".join(r.output.split())


def _record(runner, *args):
    return runner.invoke(main, ["record", "--duration", "4", *map(str, args)])


def test_record_continues_a_subjects_learner_state_without_force(runner, tmp_path):
    out = tmp_path / "subj"
    r = _record(runner, "--switching", "adaptive", "--seed", "5", "--out", out)
    assert r.exit_code == 0, r.output
    state = out / "learner.npz"
    first = Horde.load(state).n_steps
    assert first > 0
    trial1 = (out / "trial-01.mcap").read_bytes()
    r = _record(runner, "--first-trial", "2", "--seed", "5", "--learner-state", state, "--out", out)
    assert r.exit_code == 0, r.output
    assert (out / "trial-02.mcap").exists()
    assert Horde.load(state).n_steps > first  # learned on over trial 2, saved in place
    assert (out / "trial-01.mcap").read_bytes() == trial1
    assert f"learner state: {state}" in r.output
    # recordings are still never overwritten without --force
    before = (out / "trial-02.mcap").read_bytes()
    r = _record(runner, "--first-trial", "2", "--seed", "5", "--learner-state", state, "--out", out)
    assert r.exit_code != 0
    assert "--force" in r.output
    assert (out / "trial-02.mcap").read_bytes() == before


def test_record_refuses_to_overwrite_another_learner_state_without_force(runner, tmp_path):
    out = tmp_path / "subj"
    r = _record(runner, "--switching", "adaptive", "--out", out)
    assert r.exit_code == 0, r.output
    other = tmp_path / "other.npz"
    other.write_bytes((out / "learner.npz").read_bytes())
    r = _record(
        runner, "--first-trial", "2", "--learner-state", other, "--out", out
    )  # saves to OUT/learner.npz, which is not the state it started from
    assert r.exit_code != 0
    assert "use --force" in r.output


def test_info_shows_the_configuration_on_request(runner, short_trial):
    r = runner.invoke(main, ["info", str(short_trial)])
    assert r.exit_code == 0, r.output
    assert '"seed"' not in r.output
    r = runner.invoke(main, ["info", "--config", str(short_trial)])
    assert r.exit_code == 0, r.output
    assert "  config" in r.output
    assert '"seed": 3' in r.output
    r = runner.invoke(main, ["info", "--config", "--json", str(short_trial)])
    d = json.loads(r.output)[0]
    assert d["config"]["seed"] == 3
    assert d["config"]["duration_s"] == 40.0
    r = runner.invoke(main, ["info", "--json", str(short_trial)])
    assert "config" not in json.loads(r.output)[0]


def test_one_recording_is_singular(runner, tmp_path, short_trial):
    out = tmp_path / "pred.mcap"
    r = runner.invoke(main, ["replay", str(short_trial), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert f"{out}: predictions for 1 recording, pass 1 of 1" in r.output
    r = runner.invoke(main, ["info", str(out)])
    assert "predictions from 1 recording (" in r.output


def test_reproduce_options_have_help(runner):
    r = runner.invoke(main, ["reproduce", "--help"])
    text = " ".join(r.output.split())
    assert "--trials INTEGER RANGE Simulated trials to record" in text
    assert "--passes INTEGER RANGE Passes over the training trials" in text


def test_quick_start_outputs_are_ignored_by_git():
    ignored = (ROOT / ".gitignore").read_text().split()
    assert "/repro/" in ignored


def test_compiling_message_only_when_compiling(tmp_path):
    """A cold cache (its own, so the package's stays as it is) says it compiles, once; a
    warm one says nothing."""
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT.parent), *filter(None, [env.get("PYTHONPATH")])])
    code = "from dynswitch.cli import _compile_learner\n_compile_learner()\n_compile_learner()\n"
    cold = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900
    )
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.count("compiling the learner (first run only)") == 1
    assert cold.stdout == ""
    warm = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900
    )
    assert warm.returncode == 0, warm.stderr
    assert "compiling" not in warm.stderr


def test_the_simulator_compiles_in_a_child_while_the_learner_compiles(tmp_path):
    """On a cold cache of its own, the child started by warming_simulator leaves the
    simulator's kernels in numba's cache (so the processes that record load them rather
    than compile them, each at the same time)."""
    env = dict(os.environ)
    cache = tmp_path / "cache"
    env["NUMBA_CACHE_DIR"] = str(cache)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT.parent), *filter(None, [env.get("PYTHONPATH")])])
    code = (
        "from dynswitch.capture.session import warming_simulator\n"
        "with warming_simulator():\n"
        "    pass\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900
    )
    assert done.returncode == 0, done.stderr
    indexes = {p.name.split("-")[0] for p in cache.rglob("*.nbi")}
    for kernel in ("emg._block", "servo._step_read", "frame._frame", "step_records._keep_row",
                   "step_records._prepare_rows", "step_records._fill_rows"):  # fmt: skip
        assert kernel in indexes, (kernel, sorted(indexes))
