"""The sweep, evaluate and study on a real local Ray cluster: a head and a worker node, both
bound to 127.0.0.1, started and stopped by these tests. A killed worker node and an
interrupted sweep still give the table of an undisturbed single-process run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")
import polars as pl  # noqa: E402
from helpers import ray_cluster  # noqa: E402

from dynswitch.analysis.engine import LocalEngine  # noqa: E402
from dynswitch.analysis.experiments import sweep as sw  # noqa: E402

WORKTREE = Path(__file__).resolve().parents[3]
BIG_SPEC = """
[data]
recordings = "unused"
[base]  # eight fifth-axis signals: a coder a third of the paper's, for speed
signals = ["elbow_velocity", "wrist_velocity", "hand_velocity", "hand_force", "emg1_mav",
           "emg2_mav", "elbow_control_state", "wrist_control_state"]
[grid]
lambda_ = [0.9, 0.99, 0.999]
gamma = [0.98, 0.992]
trace = ["replacing", "accumulating"]
[cv]
folds = 3
passes = 2
"""
CELLS = 24


def _env() -> dict[str, str]:
    e = ray_cluster.env()
    root = str(WORKTREE.parent)
    e["PYTHONPATH"] = root + os.pathsep + e.get("PYTHONPATH", "")
    return e


@pytest.fixture(scope="module")
def cluster():
    with ray_cluster.cluster(workers=1) as c:
        yield c


@pytest.fixture(scope="module")
def population(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two simulated subjects of three 20 s trials each (seed 1)."""
    root = tmp_path_factory.mktemp("pop")
    sw.simulate({"subjects": 2, "trials": 3, "seed": 1, "duration": 20.0}, root, jobs=2)
    return root


@pytest.fixture(scope="module")
def big_spec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "spec.toml"
    p.write_text(BIG_SPEC)
    return p


@pytest.fixture(scope="module")
def undisturbed(big_spec: Path, population: Path, tmp_path_factory: pytest.TempPathFactory):
    """The sweep's table from one process, no Ray."""
    out = tmp_path_factory.mktemp("single")
    spec = sw.load_spec(big_spec, population)
    with LocalEngine(1) as e:
        res = sw.run_sweep(spec, out, e)
    assert res.done == res.cells == CELLS and not res.failed
    return pl.read_parquet(out / sw.TABLE)


def _sweep(
    spec: Path, data: Path, out: Path, address: str, env: dict[str, str] | None = None
) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "dynswitch.cli", "sweep", str(spec), "--out", str(out)]
    cmd += ["--data", str(data), "--address", address]
    return subprocess.Popen(
        cmd, env={**_env(), **(env or {})}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip


def _cells(out: Path) -> int:
    d = out / sw.CELLS
    return len(list(d.glob("*.parquet"))) if d.is_dir() else 0


def _wait_cells(proc: subprocess.Popen, out: Path, n: int, timeout_s: float = 120) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        k = _cells(out)
        if k >= n:
            return k
        time.sleep(0.05)
    raise AssertionError(f"the sweep did not finish {n} cells (exit {proc.poll()})")


def test_sweep_on_cluster_survives_a_killed_worker_node(
    cluster, big_spec, population, undisturbed, tmp_path
):
    out = tmp_path / "killed"
    proc = _sweep(big_spec, population, out, cluster.address)
    try:
        seen = _wait_cells(proc, out, 3)
        cluster.kill_worker(0)  # its raylet, object store and the cells running on it
        assert seen < CELLS, "the sweep finished before the worker node was killed"
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    table = pl.read_parquet(out / sw.TABLE)
    assert table.height == CELLS * 3
    assert table.equals(undisturbed)


def test_interrupted_sweep_resumes_to_the_same_table(
    cluster, big_spec, population, undisturbed, tmp_path
):
    out = tmp_path / "resumed"
    proc = _sweep(big_spec, population, out, cluster.address)
    try:
        _wait_cells(proc, out, 2)
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    partial = pl.read_parquet(out / sw.TABLE)
    # only whole cells, each one's rows as in the undisturbed run
    assert 0 < partial.height < undisturbed.height
    assert partial.height % 3 == 0
    finished = set(partial["cell"].to_list())
    assert partial.equals(undisturbed.filter(pl.col("cell").is_in(sorted(finished))))
    done_before = _cells(out)
    assert done_before == len(finished)
    # resumed through `--address auto`, which finds the cluster as Ray's own tools do (given
    # no cluster to find, `auto` fails: Ray raises, the command exits 1)
    proc = _sweep(big_spec, population, out, "auto", env={"RAY_ADDRESS": cluster.address})
    text, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    assert "on ray," in text
    assert f"({done_before} were already)" in text
    assert pl.read_parquet(out / sw.TABLE).equals(undisturbed)


def test_evaluate_and_study_on_cluster_equal_the_local_run(cluster, population, tmp_path):
    from dynswitch.analysis import evaluate as pipeline
    from dynswitch.analysis.crossval import EvalConfig
    from dynswitch.analysis.experiments import study as crossover
    from dynswitch.learn import LearnerConfig

    py = [sys.executable, "-m", "dynswitch.cli"]
    subject = population / "subject-01"
    ev = tmp_path / "ev-ray"
    cmd = [*py, "evaluate", str(subject), "--folds", "3", "--passes", "1", "--out", str(ev)]
    r = subprocess.run(
        [*cmd, "--ray", cluster.address], env=_env(), capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr
    local = pipeline.evaluate(
        [subject], tmp_path / "ev-local", LearnerConfig(), EvalConfig(folds=3, passes=1)
    )
    drop = ("timing", "versions")
    local = json.loads(json.dumps({k: v for k, v in local.items() if k not in drop}))
    on_ray = json.loads((ev / "report.json").read_text())
    assert {k: v for k, v in on_ray.items() if k not in drop} == local
    # the same through Ray Client (ray://HOST:PORT, the head's client server)
    ev = tmp_path / "ev-client"
    cmd = [*py, "evaluate", str(subject), "--folds", "3", "--passes", "1", "--out", str(ev)]
    r = subprocess.run(
        [*cmd, "--ray", cluster.client_address],
        env=_env(), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    on_client = json.loads((ev / "report.json").read_text())
    assert {k: v for k, v in on_client.items() if k not in drop} == local

    st = tmp_path / "st-ray"
    cmd = [*py, "study", "--subjects", "2", "--trials", "1", "--familiarisation", "1"]
    cmd += ["--duration", "4", "--out", str(st), "--ray", cluster.address]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    cfg = crossover.StudyConfig(subjects=2, trials=1, familiarisation=1, duration_s=4.0)
    crossover.run_study(cfg, tmp_path / "st-local", jobs=1)
    for name in ("report.json", *(str(p.relative_to(st)) for p in st.rglob("*.mcap"))):
        assert (st / name).read_bytes() == (tmp_path / "st-local" / name).read_bytes(), name


def test_sweep_starts_a_private_ray_instance_by_default(population, tmp_path):
    """No --address, no --local: Ray in the process, on this machine, the local table."""
    spec = tmp_path / "one.toml"
    spec.write_text(BIG_SPEC.split("[grid]")[0] + "[grid]\nlambda_ = [0.99]\n[cv]\nfolds = 3\n")
    out = tmp_path / "default"
    cmd = [sys.executable, "-m", "dynswitch.cli", "sweep", str(spec), "--out", str(out)]
    cmd += ["--data", str(population), "--workers", "1"]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "on ray, 1 worker" in r.stdout
    with LocalEngine(1) as e:
        sw.run_sweep(sw.load_spec(spec, population), tmp_path / "local", e)
    assert pl.read_parquet(out / sw.TABLE).equals(pl.read_parquet(tmp_path / "local" / sw.TABLE))
