"""A sweep's private Ray instance as a user meets it: every socket of the sweep's processes
listens on loopback only, whether Ray was imported first or another Ray instance runs on the
machine (which it never joins); the workers' warnings reach the user on Ray as they do
locally; an address that is not Ray is refused at once; a signal while Ray starts stops the
sweep; more workers than cores are refused."""

from __future__ import annotations

import contextlib
import ipaddress
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

pytest.importorskip("ray")
from helpers import ray_cluster  # noqa: E402

import dynswitch  # noqa: E402
from dynswitch.analysis.experiments import sweep as sw  # noqa: E402
from dynswitch.cli import main  # noqa: E402

SPEC = """
[data]
simulate = {subjects = 1, trials = 3, seed = 1, duration = 4}
[grid]
lambda_ = [0.9, 0.99]
[cv]
folds = 3
passes = 1
"""
DATA_SPEC = SPEC.replace("simulate = {subjects = 1, trials = 3, seed = 1, duration = 4}", "")
DATA_SPEC = DATA_SPEC.replace("[data]\n", '[data]\nrecordings = "unused"')
RAY_FIRST = "import ray, sys; from dynswitch.cli import main; main(prog_name='dynswitch')"
"""The command line in a process that imported Ray before dynswitch did."""
TCP_LISTEN, UDP_BOUND = "0A", "07"


def _env(**extra: str) -> dict[str, str]:
    """The environment of a user's shell: none of Ray's loopback settings, this package on
    the path. ``extra`` is added."""
    e = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    root = str(Path(dynswitch.__file__).resolve().parent.parent)
    e["PYTHONPATH"] = os.pathsep.join([root, e.get("PYTHONPATH", "")])
    e["RAY_USAGE_STATS_ENABLED"] = "0"  # nothing a test runs talks beyond this machine
    return {**e, **extra}


def _tree(pid: int) -> set[int]:
    """``pid`` and every process descended from it (from /proc)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                stat = (d / "stat").read_text()
                parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, grew = {pid}, True
    while grew:
        more = {p for p, pp in parents.items() if pp in tree} - tree
        tree |= more
        grew = bool(more)
    return tree


def _inodes(pids: set[int]) -> dict[str, int]:
    """The socket inodes the processes ``pids`` hold, each with one holder's pid."""
    out: dict[str, int] = {}
    for pid in pids:
        with contextlib.suppress(OSError):
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with contextlib.suppress(OSError):
                    target = os.readlink(fd)
                    if target.startswith("socket:["):
                        out[target[8:-1]] = pid
    return out


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """An address of /proc/net/{tcp,udp}[6]: 32-bit words in the host's (little-endian)
    byte order."""
    raw = bytes.fromhex(hex_addr)
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    return ipaddress.ip_address(words)


def _listening(pids: set[int]) -> list[tuple[str, str, int, int]]:
    """(protocol, address, port, pid) of every TCP socket listening and UDP socket bound
    that the processes ``pids`` hold."""
    held = _inodes(pids)
    found = []
    for proto, state in (("tcp", TCP_LISTEN), ("tcp6", TCP_LISTEN), ("udp", UDP_BOUND)):
        for p in (proto, "udp6") if proto == "udp" else (proto,):
            with contextlib.suppress(OSError):
                for line in Path(f"/proc/net/{p}").read_text().splitlines()[1:]:
                    f = line.split()
                    if f[3] == state and f[9] in held:
                        host, port = f[1].split(":")
                        found.append((p, str(_address(host)), int(port, 16), held[f[9]]))
    return found


def _is_loopback(addr: str) -> bool:
    a = ipaddress.ip_address(addr)
    mapped = getattr(a, "ipv4_mapped", None)
    return a.is_loopback or (mapped is not None and mapped.is_loopback)


def _sweep_cmd(spec: Path, out: Path, *args: str, ray_first: bool = False) -> list[str]:
    head = [sys.executable, "-c", RAY_FIRST] if ray_first else [sys.executable, "-m"]
    head += [] if ray_first else ["dynswitch.cli"]
    return [*head, "sweep", str(spec), "--out", str(out), *args]


def _watch_sockets(cmd: list[str], env: dict[str, str], timeout_s: float = 300):
    """Run ``cmd``, sampling the listening sockets of its process tree until it exits:
    (exit status, stdout, stderr, every socket seen, names of the processes seen)."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seen: set[tuple[str, str, int, int]] = set()
    names: set[str] = set()
    deadline = time.monotonic() + timeout_s
    out: list[bytes] = []
    err: list[bytes] = []
    readers = [
        threading.Thread(target=lambda: out.append(proc.stdout.read()), daemon=True),
        threading.Thread(target=lambda: err.append(proc.stderr.read()), daemon=True),
    ]
    for t in readers:
        t.start()
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            tree = _tree(proc.pid)
            for pid in tree:
                with contextlib.suppress(OSError):
                    names.add(Path(f"/proc/{pid}/comm").read_text().strip())
            seen |= set(_listening(tree))
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=60)
        for t in readers:
            t.join(timeout=60)
    return proc.returncode, b"".join(out).decode(), b"".join(err).decode(), seen, names


@pytest.fixture(scope="module")
def another_ray() -> Iterator[ray_cluster.Cluster]:
    """An unrelated Ray instance on this machine (its own directory and ports, on loopback),
    as another user's `ray start --head` would be."""
    with ray_cluster.cluster(workers=0) as c:
        yield c


@pytest.mark.slow
@pytest.mark.parametrize("how", ["alone", "ray imported first", "beside another Ray"])
def test_a_private_sweep_listens_on_loopback_only(how, tmp_path, request):
    """Every TCP socket listening and UDP socket bound by the sweep's processes (the command,
    Ray's GCS, raylet, agents and workers) is on a loopback address; beside another Ray
    instance, named by RAY_ADDRESS too, the sweep starts its own rather than joining it."""
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    home = tmp_path / "home"
    home.mkdir()
    env = _env(HOME=str(home))
    if how == "beside another Ray":
        other = request.getfixturevalue("another_ray")
        env["RAY_ADDRESS"] = other.address
    cmd = _sweep_cmd(spec, tmp_path / "out", "--workers", "2", ray_first=how != "alone")
    code, out, err, seen, names = _watch_sockets(cmd, env)
    assert code == 0, err
    assert "2 of 2 cells finished" in out and "on ray, 2 workers" in out
    assert {"gcs_server", "raylet"} <= names, names  # Ray ran in the watched tree
    assert seen, "no listening socket seen: the watch missed Ray"
    beyond = sorted(s for s in seen if not _is_loopback(s[1]))
    assert not beyond, f"listening beyond loopback (proto, address, port, pid): {beyond}"
    # the private instance's token is its own: the user's token file is never made
    assert not (home / ".ray").exists()
    if how == "beside another Ray":
        assert other.alive_nodes() == 1  # the other instance still runs, undisturbed


@contextlib.contextmanager
def _server(reply: bytes | None) -> Iterator[str]:
    """A loopback TCP server that accepts connections and writes ``reply`` once to each
    (None: says nothing), keeping them open; its HOST:PORT."""
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(0.2)
    held: list[socket.socket] = []
    done = threading.Event()

    def serve() -> None:
        while not done.is_set():
            with contextlib.suppress(OSError):
                c, _ = srv.accept()
                held.append(c)
                if reply is not None:
                    c.sendall(reply)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield f"127.0.0.1:{srv.getsockname()[1]}"
    finally:
        done.set()
        t.join(timeout=10)
        for c in held:
            c.close()
        srv.close()


@pytest.mark.parametrize(
    ("reply", "scheme"),
    [(None, ""), (b"220 smtp.example ESMTP ready\r\n" * 4, ""), (None, "ray://")],
    ids=["silent", "garbage", "silent ray client"],
)
def test_an_address_that_is_not_ray_is_refused_at_once(reply, scheme, tmp_path):
    """A TCP service that is not Ray: one line and exit 1, not a join that hangs for
    minutes (the subprocess's bound is generous; the refusal takes seconds)."""
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    with _server(reply) as hostport:
        address = scheme + hostport
        cmd = _sweep_cmd(spec, tmp_path / "out", "--address", address)
        r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=90)
    assert r.returncode == 1, r.stderr
    line = f"Error: {address} is not a Ray cluster: it does not answer as Ray's servers (gRPC) do"
    assert r.stderr.strip().splitlines()[-1] == line
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def _signal_while_ray_starts(cmd: list[str], sig: int, out: Path) -> tuple[int, bytes, bytes]:
    """Run ``cmd``, send ``sig`` once Ray's first server (its GCS) runs and before ``out``
    holds anything, and wait for it: (exit status, stdout, stderr). Ray's processes must
    be gone within a minute of the exit."""
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        ray_pids: set[int] = set()
        while not ray_pids and time.monotonic() < deadline and proc.poll() is None:
            for pid in _tree(proc.pid) - {proc.pid}:
                with contextlib.suppress(OSError):
                    if Path(f"/proc/{pid}/comm").read_text().strip() == "gcs_server":
                        ray_pids.add(pid)
            time.sleep(0.02)
        assert ray_pids, f"Ray's GCS never started (exit {proc.poll()})"
        assert not list(out.rglob("*.mcap")) and not (out / sw.CELLS).exists(), (
            "work was under way before the signal"
        )
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=60)
    deadline = time.monotonic() + 60
    while any(Path(f"/proc/{p}").exists() for p in ray_pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(Path(f"/proc/{p}").exists() for p in ray_pids), "Ray's GCS still runs"
    return proc.returncode, stdout, stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_ray_starts_stops_the_sweep(sig, tmp_path):
    """The signal arrives once Ray's first server runs and before any cell has: the sweep
    exits with 128 + the signal, no cell ran, and Ray's processes are gone."""
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    code, stdout, stderr = _signal_while_ray_starts(
        _sweep_cmd(spec, out, "--workers", "2"), sig, out
    )
    assert code == 128 + sig, stderr.decode()
    assert b"Traceback" not in stderr
    assert b"cells finished" not in stdout
    cells = out / sw.CELLS
    assert not cells.exists() or not list(cells.glob("*.parquet"))
    assert not (out / "summary.md").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_ray_starts_stops_the_study(sig, tmp_path):
    """The same for `study --ray`: it caught the signals only once Ray had started."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "dynswitch.cli", "study", "--subjects", "1", "--trials", "1"]
    cmd += ["--familiarisation", "0", "--duration", "4", "--ray", "--out", str(out)]
    code, _stdout, stderr = _signal_while_ray_starts(cmd, sig, out)
    assert code == 128 + sig, stderr.decode()
    assert b"Traceback" not in stderr
    assert not list(out.rglob("*.mcap")) and not (out / "report.json").exists()


def _damaged_population(root: Path) -> Path:
    """One simulated subject of three 4 s trials, the last cut to two thirds of its size."""
    sw.simulate({"subjects": 1, "trials": 3, "seed": 1, "duration": 4.0}, root, jobs=1)
    last = sorted(root.rglob("*.mcap"))[-1]
    data = last.read_bytes()
    last.write_bytes(data[: len(data) * 2 // 3])
    return root


@pytest.mark.slow
def test_warnings_of_the_workers_reach_the_user_on_every_engine(tmp_path):
    """The same damaged recordings warn the same lines, once each, locally (forked workers),
    in one process, and on Ray; summary.md lists them."""
    data = _damaged_population(tmp_path / "pop")
    spec = tmp_path / "spec.toml"
    spec.write_text(DATA_SPEC)
    seen = {}
    for engine, args in {
        "local": ["--local", "--workers", "2"],
        "one process": ["--local", "--workers", "1"],
        "ray": ["--workers", "2"],
    }.items():
        out = tmp_path / engine.replace(" ", "-")
        cmd = _sweep_cmd(spec, out, "--data", str(data), *args)
        r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        warned = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
        assert len(warned) == len(set(warned)), f"{engine}: a warning repeated: {warned}"
        summary = (out / "summary.md").read_text()
        listed = summary.split("## Warnings\n\n", 1)[1].strip().splitlines()
        assert listed == [ln.replace("warning: ", "- ", 1) for ln in warned], engine
        seen[engine] = warned
    assert seen["local"], "the damaged recording gave no warning"
    assert any("trial-03.mcap" in w and "damaged" in w for w in seen["local"])
    assert seen["one process"] == seen["local"] == seen["ray"]


@pytest.mark.parametrize(
    "args",
    [
        ["sweep", "SPEC", "--out", "OUT", "--jobs"],
        ["sweep", "SPEC", "--out", "OUT", "--local", "--jobs"],
        ["evaluate", "REC", "REC", "--out", "OUT", "--jobs"],
        ["evaluate", "REC", "REC", "--out", "OUT", "--ray", "--jobs"],
        ["study", "--subjects", "2", "--trials", "1", "--out", "OUT", "--jobs"],
        ["record", "--trials", "4", "--out", "OUT", "--jobs"],
    ],
    ids=["sweep", "sweep --local", "evaluate", "evaluate --ray", "study", "record"],
)
def test_more_workers_than_cores_are_refused_in_one_line(args, tmp_path, short_trial):
    cores = os.cpu_count() or 1
    if cores >= 64:
        pytest.skip("the options' own range stops at 64")
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    subs = {"SPEC": str(spec), "OUT": str(tmp_path / "out"), "REC": str(short_trial)}
    argv = [subs.get(a, a) for a in args] + [str(cores + 1)]
    r = CliRunner().invoke(main, argv)
    option = args[-1]
    assert r.exit_code == 1, r.output
    assert r.output.strip().splitlines() == [
        f"Error: {option} {cores + 1}: more than this machine's {cores} "
        f"core{'s' if cores != 1 else ''}"
    ]
    assert not (tmp_path / "out").exists()
