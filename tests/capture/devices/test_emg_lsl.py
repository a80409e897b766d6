"""The Lab Streaming Layer EMG source against a real liblsl outlet and inlet.

liblsl finds streams by multicast and broadcast, which must not leave this machine. So the
outlet and the inlet run in subprocesses inside a network namespace the test creates, which
holds nothing but a loopback interface: no packet has anywhere else to go. The test needs
root and ``ip``; without them it is skipped with the reason.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import uuid

import numpy as np
import pytest

pytest.importorskip("pylsl")

LSL_CONFIG = """\
[ports]
IPv6 = disable
[multicast]
ResolveScope = machine
[lab]
KnownPeers = {127.0.0.1}
"""

OUTLET = """\
import sys, time
import numpy as np
import pylsl

name, total, gap_at, gap_len = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
info = pylsl.StreamInfo(name, "EMG", 3, 2000.0, pylsl.cf_double64, "dynswitch-test-" + name)
out = pylsl.StreamOutlet(info, chunk_size=20)
if not out.wait_for_consumers(20.0):
    sys.exit(3)
t0 = pylsl.local_clock()
i = 0
deadline = time.monotonic() + 30.0
while i < total and time.monotonic() < deadline:
    for j in range(i, i + 20):
        if gap_at <= j < gap_at + gap_len:
            continue  # these samples are lost on the way
        out.push_sample([c + j * 1e-6 for c in range(3)], t0 + j / 2000.0)
    i += 20
    time.sleep(0.01)  # 20 samples per 10 ms: 2 kHz
end = time.monotonic() + 5.0
while out.have_consumers() and time.monotonic() < end:  # until the inlet has drained it
    time.sleep(0.02)
"""

INLET = """\
import json, sys
from dynswitch.capture.devices.emg_sources import LslEmgSource

name, want = sys.argv[1], int(sys.argv[2])
src = LslEmgSource(name, resolve_timeout_s=20.0, read_timeout_s=5.0)
src.start()
blocks = []
while not blocks or blocks[-1][0] + 40 < want:
    b = src.read(40)
    blocks.append([b.first_index, b.gap, b.samples.tolist()])
src.stop()
print(json.dumps({"rate": src.sample_rate_hz, "blocks": blocks, "gaps": src.gaps}))
"""


def _netns_available() -> str:
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "creating a network namespace needs root"
    if shutil.which("ip") is None:
        return "the ip tool (iproute2) is not installed"
    return ""


@pytest.fixture
def netns():
    reason = _netns_available()
    if reason:
        pytest.skip(reason)
    name = f"dynswitch-lsl-{uuid.uuid4().hex[:8]}"
    made = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot create a network namespace: {made.stderr.strip()}")
    try:
        subprocess.run(["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"], check=True)
        links = subprocess.run(
            ["ip", "netns", "exec", name, "ip", "-o", "link", "show"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        # the namespace must hold the loopback interface and nothing else
        assert [ln.split(":")[1].strip() for ln in links.splitlines()] == ["lo"]
        yield name
    finally:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True)


def test_lsl_source_reads_a_real_stream_with_true_indices_and_a_recorded_gap(netns, tmp_path):
    cfg = tmp_path / "lsl_api.cfg"
    cfg.write_text(LSL_CONFIG)
    (tmp_path / "outlet.py").write_text(OUTLET)
    (tmp_path / "inlet.py").write_text(INLET)
    env = {**os.environ, "LSLAPICFG": str(cfg)}
    name = f"emg-{uuid.uuid4().hex[:6]}"
    total, gap_at, gap_len = 3200, 1000, 120
    run = ["ip", "netns", "exec", netns, sys.executable]
    outlet = subprocess.Popen(
        [*run, str(tmp_path / "outlet.py"), name, str(total), str(gap_at), str(gap_len)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        inlet = subprocess.run(
            [*run, str(tmp_path / "inlet.py"), name, str(total - 200)],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        outlet.wait(timeout=60)
    assert inlet.returncode == 0, inlet.stderr[-2000:]
    out = json.loads(inlet.stdout.strip().splitlines()[-1])
    assert out["rate"] == 2000.0
    blocks = out["blocks"]
    expect = blocks[0][0]
    assert expect == 0
    gaps = 0
    for first, gap, samples in blocks:
        assert first == expect + gap  # a gap moves the index on by exactly what was lost
        gaps += gap
        x = np.array(samples)
        assert x.shape == (3, 40)
        idx = first + np.arange(40)
        for c in range(3):
            # the value encodes the sample's true index: no sample is misplaced
            np.testing.assert_allclose(x[c], c + idx * 1e-6, atol=1e-9)
        expect = first + 40
    assert gaps == gap_len == out["gaps"]
