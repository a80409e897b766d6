"""`dynswitch record` on the emulated bus with online learning, and `dynswitch rig check`."""

from __future__ import annotations

import json
import re

import pytest
from click.testing import CliRunner

pytest.importorskip("dynamixel_sdk")

from dynswitch.cli import main  # noqa: E402
from dynswitch.learn import Horde  # noqa: E402
from dynswitch.replay.scan import scan  # noqa: E402
from dynswitch.schemas import topics  # noqa: E402


@pytest.fixture
def runner():
    return CliRunner()


def test_record_emulated_adaptive_saves_state_and_shows_the_display(runner, tmp_path):
    out = tmp_path / "d"
    args = ["record", "--servo-port", "emulated", "--duration", "3", "--out", str(out)]
    res = runner.invoke(main, [*args, "--switching", "adaptive", "--status", "--chime"])
    assert res.exit_code == 0, res.output
    assert "trial-01.mcap: 150 steps (3.0 s)" in res.stdout
    assert "selected: elbow" in res.stderr and "next: wrist > hand > shoulder" in res.stderr
    s = scan(out / "trial-01.mcap")
    assert s.complete and topics.PREDICTIONS in {c.topic for c in s.channels.values()}
    assert s.metadata["dynswitch"]["switching"] == "adaptive"
    h = Horde.load(out / "learner.npz")
    assert h.n_steps == 150
    # a second session starts from that state and saves where it is told
    res = runner.invoke(
        main,
        [
            *args[:-1],
            str(tmp_path / "e"),
            "--switching",
            "adaptive",
            "--learner-state",
            str(out / "learner.npz"),
            "--save-state",
            str(tmp_path / "after.npz"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert Horde.load(tmp_path / "after.npz").n_steps == 300
    # the state is not overwritten without --force
    res = runner.invoke(main, [*args, "--switching", "adaptive"])
    assert res.exit_code != 0 and "exists" in res.output


def test_unplugged_bus_ends_with_a_valid_file_and_a_one_line_error(runner, tmp_path):
    out = tmp_path / "d"
    res = runner.invoke(
        main,
        [
            "record",
            "--servo-port",
            "emulated",
            "--servo-faults",
            "overload@0.5:4,unplug@1",
            "--duration",
            "5",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 1
    assert "recording ended by a device failure: servo bus" in res.stderr
    assert "Traceback" not in res.output
    assert "faults, device failure" in res.stdout
    s = scan(out / "trial-01.mcap")
    assert s.complete and not s.damaged


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--rig", "mtt"], "--servo-port"),
        (["--rig", "mtt", "--servo-port", "/dev/ttyUSB9"], "--emg"),
        (["--switching", "adaptive", "--no-learn"], "needs the online learner"),
        (["--emg", "nidaq:Dev1/ai0:2"], "simulated EMG"),
        (["--servo-faults", "drop=0.1"], "emulated bus only"),
        (["--servo-port", "emulated", "--servo-faults", "fire@2"], "bad fault"),
    ],
)
def test_rig_options_that_cannot_run_are_refused_in_one_line(runner, tmp_path, extra, message):
    res = runner.invoke(main, ["record", "--out", str(tmp_path / "d"), *extra])
    assert res.exit_code != 0
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "d" / "trial-01.mcap").exists()


def test_rig_check_finds_the_emulated_servos_and_reads_emg(runner):
    res = runner.invoke(
        main, ["rig", "check", "--servo-port", "emulated", "--emg", "sim", "--seconds", "1"]
    )
    assert res.exit_code == 0, res.output
    assert res.stdout.count("model 12 firmware 24") == 4
    assert "2000 samples per channel at 2000 Hz, 0 samples lost, contiguous" in res.stdout
    res = runner.invoke(main, ["rig", "check", "--servo-port", "emulated", "--json"])
    out = json.loads(res.stdout)
    assert out["ok"] and [s["joint"] for s in out["servos"]["servos"]] == [
        "shoulder",
        "elbow",
        "wrist",
        "hand",
    ]
    assert all(s["state"]["voltage_v"] == 12.0 for s in out["servos"]["servos"])


def test_rig_check_counts_short_and_garbled_replies_as_bus_faults(runner):
    """A short reply made the SDK's ping raise IndexError out of `rig check`: on a serial
    port (here the emulator's pty, driven as the real arm's would be) it is a lost reply,
    asked again, never a traceback."""
    from dynswitch.capture.control import ControlConfig
    from dynswitch.capture.devices.ax12_emulator import Ax12Emulator
    from dynswitch.capture.devices.rig_check import check_servos
    from dynswitch.capture.sim.world import SimConfig, SimWorld

    world = SimWorld(SimConfig(), ControlConfig(), 0, 1)
    with Ax12Emulator(world.servos) as emu:
        for sid in (1, 2, 3, 4):
            emu.inject(sid, "short", 1)  # each ping's READ of the model number
        check = check_servos(emu.port_name)
        # the real arm's timing: a busy host may keep a servo from answering every ping,
        # which the check reports; every servo found had its short reply, and got past it
        found = [s for s in check.servos if s.found]
        assert emu.shortened >= len(found) >= 1
        assert all(s.model_number == 12 for s in found)
        assert all(s.problem for s in check.servos if not s.found)
        emu.inject(2, "garbled", 2)
        emu.inject(3, "short", 2)
        res = runner.invoke(main, ["rig", "check", "--servo-port", emu.port_name, "--json"])
        assert res.exception is None or isinstance(res.exception, SystemExit), res.output
        assert "Traceback" not in res.output and emu.garbled == 2
        assert json.loads(res.stdout)["servos"]["port"] == emu.port_name


def test_rig_check_reports_missing_servos_and_ports(runner):
    res = runner.invoke(main, ["rig", "check", "--servo-port", "emulated", "--ids", "1,2,3,9"])
    assert res.exit_code == 1
    assert "id 9 (hand): not found" in res.stdout and "PROBLEMS FOUND" in res.stdout
    res = runner.invoke(main, ["rig", "check", "--servo-port", "/dev/ttyUSB-none"])
    assert res.exit_code == 1 and "cannot open servo bus" in res.output
    assert "Traceback" not in res.output
    res = runner.invoke(main, ["rig", "check"])
    assert res.exit_code == 2


def test_record_mtt_rig_end_to_end_on_a_serial_bus_and_a_daq(runner, tmp_path, monkeypatch):
    """The MTT path whole: the bus driver on a serial port (the emulator's pty, servos held
    still), EMG and grip force from NI-DAQmx through the library's interpreter seam, at real
    time, with wall-clock log times."""
    import time

    import numpy as np
    from mcap.reader import make_reader
    from nidaqmx import utils as daq_utils
    from test_emg_nidaq import DaqInterpreter

    from dynswitch.capture.control import ControlConfig
    from dynswitch.capture.devices.ax12_emulator import Ax12Emulator
    from dynswitch.capture.sim.world import SimConfig, SimWorld
    from dynswitch.schemas import catalogue

    daq = DaqInterpreter()
    monkeypatch.setattr(daq_utils, "_select_interpreter", lambda *a, **k: daq)
    world = SimWorld(SimConfig(), ControlConfig(), 0, 1)
    before_ns = time.time_ns()
    with Ax12Emulator(world.servos) as emu:
        res = runner.invoke(
            main,
            [
                "record",
                "--rig",
                "mtt",
                "--servo-port",
                emu.port_name,
                "--emg",
                "nidaq:Dev1/ai0:2",
                "--force-sensor",
                "nidaq:Dev1/ai3",
                "--duration",
                "1",
                "--subject",
                "s01",
                "--out",
                str(tmp_path),
            ],
        )
    assert res.exit_code == 0, res.output
    assert "50 steps (1.0 s)" in res.stdout
    path = tmp_path / "trial-01.mcap"
    s = scan(path)
    assert s.complete and s.metadata["dynswitch"]["rig"] == "mtt"
    assert "nidaq:Dev1/ai0:2" in s.metadata["rig"]["description"]
    assert daq.tasks[1]["chans"] == ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2", "Dev1/ai3"]
    assert daq.tasks[1]["closed"]
    force_col = catalogue.signal_index("hand_force")
    with open(path, "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    log_times = [m.log_time for _, _, m in msgs]
    assert min(log_times) >= before_ns  # the real rig's clock: Unix time now
    from dynswitch.schemas import signals_pb2

    sig = [signals_pb2.Signals.FromString(m.data) for _, c, m in msgs if c.topic == topics.SIGNALS]
    assert len(sig) == 50
    # steps that missed their deadline are counted as the host allows, and said as recorded
    from dynswitch.schemas import control_pb2

    ctl = [control_pb2.Control.FromString(m.data) for _, c, m in msgs if c.topic == topics.CONTROL]
    n = ctl[-1].timing.overruns
    said = f"{n} overrun" + ("" if n == 1 else "s")
    assert len(ctl) == 50 and re.search(rf"\b{said}\b", res.stdout), res.stdout
    force = np.array([getattr(x.raw, catalogue.SIGNAL_NAMES[force_col]) for x in sig])
    np.testing.assert_allclose(force, 3.0, atol=0.01)  # channel 3 of the DAQ, in volts


def test_rig_check_reads_a_daq_through_nidaqmx(runner, monkeypatch):
    from nidaqmx import utils as daq_utils
    from test_emg_nidaq import DaqInterpreter

    daq = DaqInterpreter()
    monkeypatch.setattr(daq_utils, "_select_interpreter", lambda *a, **k: daq)
    res = runner.invoke(
        main,
        [
            "rig",
            "check",
            "--emg",
            "nidaq:Dev1/ai0:2",
            "--force-sensor",
            "nidaq:Dev1/ai3",
            "--seconds",
            "0.5",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    e = json.loads(res.stdout)["emg"]
    assert e["samples"] == 1000 and e["gaps"] == 0 and e["contiguous"]
    # the fake DAQ's channel c reads c + index * 1e-6 volts
    assert [round(m) for m in e["mav_v"]] == [0, 1, 2]
    assert e["force_v"] == pytest.approx(3.0, abs=0.01)
    assert daq.tasks[1]["closed"]
