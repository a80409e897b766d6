"""A real Ray cluster on this machine for tests and benchmarks: a head node and worker nodes,
each a `ray start --block` in a process group of its own, every server bound to 127.0.0.1,
usage statistics off, its own temporary directory and ports. Only these processes are ever
stopped (their process groups), never anyone else's Ray.

Ray replaces a loopback ``--node-ip-address`` with the machine's routable address unless it
runs in its single-machine mode, and that mode refuses to add worker nodes. Each node is
therefore started through a small launcher that keeps the address it is given and starts the
node's processes in single-machine mode (so they too keep to loopback).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

LAUNCHER = """
import os, sys
os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
import ray._private.ray_constants as constants
constants.ENABLE_RAY_CLUSTER = True  # this process may add a node; its children keep loopback
import ray._private.services as services
services.resolve_ip_for_localhost = lambda host: host
from ray.scripts.scripts import main
sys.argv = ["ray", *sys.argv[1:]]
main()
"""
HOST = "127.0.0.1"
STORE = 100_000_000
TOKEN = secrets.token_hex(32)
"""The authentication token of every Ray process the tests start (Ray's token mode, on by
default: ``ray start --head`` refuses to start without one). Given through the environment,
so the tests never read or write the user's own token file, and no process outside the
tests can join their clusters."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["RAY_USAGE_STATS_ENABLED"] = "0"
    e["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    e["RAY_AUTH_MODE"] = "token"
    e["RAY_AUTH_TOKEN"] = TOKEN
    e.pop("RAY_AUTH_TOKEN_PATH", None)
    # the head's Ray Client proxy waits this long (30 s by default) for the server process
    # it starts for each client; on a loaded machine that process can take longer to start
    e["RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S"] = "300"
    e.pop("RAY_ADDRESS", None)
    return e


class Cluster:
    """Start with :meth:`start`; :meth:`kill_worker` kills one worker node's processes."""

    def __init__(self, workers: int = 1, cpus_per_node: int = 1, head_cpus: int = 1) -> None:
        self.workers = workers
        self.cpus = cpus_per_node
        self.head_cpus = head_cpus
        # a short root: Ray's unix socket paths must stay under about 107 characters
        self.temp = Path(tempfile.mkdtemp(prefix="rc"))
        self.port = free_port()
        self.address = f"{HOST}:{self.port}"
        self.client_port = free_port()  # Ray Client's server on the head: ray://HOST:PORT
        self.client_address = f"ray://{HOST}:{self.client_port}"
        self.nodes: list[subprocess.Popen] = []

    def _node(self, args: list[str], log: str) -> subprocess.Popen:
        common = [
            "--block",
            "--node-ip-address",
            HOST,
            "--object-store-memory",
            str(STORE),
            "--temp-dir",
            str(self.temp),
            "--disable-usage-stats",
            "--node-manager-port",
            str(free_port()),
            "--object-manager-port",
            str(free_port()),
            "--metrics-export-port",
            str(free_port()),
        ]
        out = open(self.temp / log, "wb")  # noqa: SIM115 - kept open for the node's life
        return subprocess.Popen(
            [sys.executable, "-c", LAUNCHER, "start", *args, *common],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env(),
            start_new_session=True,  # its own process group: stopped as a whole, alone
        )

    def start(self, timeout_s: float = 90.0) -> Cluster:
        head = [
            "--head",
            "--port",
            str(self.port),
            "--num-cpus",
            str(self.head_cpus),
            "--include-dashboard",
            "false",
            "--ray-client-server-port",
            str(self.client_port),
        ]
        self.nodes.append(self._node(head, "head.log"))
        self._wait_nodes(1, timeout_s)
        for k in range(self.workers):
            args = ["--address", self.address, "--num-cpus", str(self.cpus)]
            self.nodes.append(self._node(args, f"worker-{k}.log"))
        self._wait_nodes(1 + self.workers, timeout_s)
        return self

    def alive_nodes(self) -> int:
        """Nodes the head counts as alive (asked from a fresh process, bounded in time)."""
        code = (
            "import os, ray\n"
            f"ray.init(address='{self.address}', _node_ip_address='{HOST}', "
            "include_dashboard=False, logging_level='ERROR', log_to_driver=False)\n"
            "print(sum(1 for n in ray.nodes() if n['Alive']))\n"
        )
        try:
            r = subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, env=env(), timeout=60
            )
        except subprocess.TimeoutExpired:
            return 0
        lines = r.stdout.strip().splitlines()
        return int(lines[-1]) if r.returncode == 0 and lines else 0

    def _wait_nodes(self, n: int, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(p.poll() is not None for p in self.nodes):
                raise RuntimeError(f"a Ray node exited while starting: {self._log_tails()}")
            if self.alive_nodes() >= n:
                return
            time.sleep(1.0)
        raise RuntimeError(
            f"Ray cluster not up with {n} nodes after {timeout_s} s: {self._log_tails()}"
        )

    def _log_tails(self) -> str:
        """The last lines of each node's log (the directory goes when the cluster stops)."""
        tails = []
        for log in sorted(self.temp.glob("*.log")):
            lines = log.read_text(errors="replace").strip().splitlines()[-5:]
            tails.append(f"{log.name}: " + " | ".join(lines))
        return "; ".join(tails) or "no logs"

    def kill_worker(self, k: int = 0) -> None:
        """SIGKILL worker node ``k``: its raylet, its object store and its workers at once."""
        p = self.nodes[1 + k]
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)

    def stop(self) -> None:
        for p in reversed(self.nodes):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 3
        for p in reversed(self.nodes):
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)  # whatever of the group is left
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        shutil.rmtree(self.temp, ignore_errors=True)


@contextlib.contextmanager
def cluster(workers: int = 1, cpus_per_node: int = 1, head_cpus: int = 1) -> Iterator[Cluster]:
    """A cluster started afresh (new ports, new directory) once more if its first start
    fails: on a loaded machine a node can lose the race for a free port, or give up on
    starting; a second failure is the test's error, with the nodes' last log lines."""
    for attempt in (1, 2):
        c = Cluster(workers, cpus_per_node, head_cpus)
        try:
            c.start()
            break
        except RuntimeError:
            c.stop()
            if attempt == 2:
                raise
    try:
        yield c
    finally:
        c.stop()
