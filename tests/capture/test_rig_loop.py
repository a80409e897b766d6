"""The control loop on rigs other than the default simulation: the simulated arm over the
emulated Protocol 1.0 bus, injected faults, unplugging, adaptive switching with the online
learner, and switch detection and proportional control on synthetic EMG with known answers."""

from __future__ import annotations

import os
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

pytest.importorskip("dynamixel_sdk")

from dynswitch.capture.config import RecordConfig  # noqa: E402
from dynswitch.capture.control import ControlConfig, SwitchDetector, proportional_velocity  # noqa: E402
from dynswitch.capture.devices.interfaces import EmgBlock  # noqa: E402
from dynswitch.capture.emg import mav  # noqa: E402
from dynswitch.capture.loop import RigLoop  # noqa: E402
from dynswitch.capture.recorder import Recorder  # noqa: E402
from dynswitch.capture.rig import RigConfig, record_trial  # noqa: E402
from dynswitch.capture.session import metadata  # noqa: E402
from dynswitch.capture.sim.world import SimConfig, SimServoBus, SimWorld  # noqa: E402
from dynswitch.learn import Horde, LearnerConfig, switching_order  # noqa: E402
from dynswitch.replay.scan import scan  # noqa: E402
from dynswitch.schemas import (  # noqa: E402
    ax12,  # noqa: E402
    common_pb2,
    topics,
)
from dynswitch.schemas.errors import ConfigError  # noqa: E402

JOINT = {
    common_pb2.JOINT_SHOULDER: 0,
    common_pb2.JOINT_ELBOW: 1,
    common_pb2.JOINT_WRIST: 2,
    common_pb2.JOINT_HAND: 3,
}


def read_topics(path) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, _, msg in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages(log_time_order=True):
            out[channel.topic].append(msg)
    return out


def late_notes(t: dict[str, list]) -> dict[int, set[int]]:
    """The servo ids lost to the emulator's lateness, by step, from the recorded notes."""
    out: dict[int, set[int]] = defaultdict(set)
    for e in t[topics.EVENTS]:
        if e.kind == 6 and "answered late" in e.text:  # TASK_EVENT_KIND_NOTE
            out[e.step].add(int(e.text.split()[1]))
    return out


def lost_not_late(t: dict[str, list]) -> list[tuple[int, int]]:
    """(step, servo id) of every servo recorded without a valid reply, where no note says
    the emulator answered it late: the servos the bus lost."""
    late = late_notes(t)
    out = []
    stale: set[int] = set()
    for m in t[topics.SERVOS]:
        for s in m.servos:
            if not s.ok and s.id not in late.get(m.step, set()) and s.id not in stale:
                out.append((m.step, s.id))
        # a servo still lost in the next steps keeps the cause it had
        stale = {s.id for s in m.servos if not s.ok}
    return out


def test_emulated_bus_with_adaptive_learning_records_every_topic(tmp_path):
    path = tmp_path / "trial-01.mcap"
    horde = Horde(LearnerConfig())
    cfg = RecordConfig(seed=2, duration_s=12.0, switching="adaptive")
    res = record_trial(cfg, RigConfig(servo_port="emulated"), path, learner=horde)
    # nothing injected: no fault (a reply a busy host delayed is a note, not a fault)
    assert res.steps == 600 and res.reason == "duration reached" and res.faults == 0
    assert res.presses > 0
    t = read_topics(path)
    assert set(t) == set(topics.RIG_TOPICS) | {topics.PREDICTIONS}
    for topic in (topics.SIGNALS, topics.SERVOS, topics.EMG, topics.CONTROL, topics.PREDICTIONS):
        assert len(t[topic]) == 600
    assert all(m.bus.connected for m in t[topics.SERVOS]) and lost_not_late(t) == []
    assert len(late_notes(t)) <= res.emulator_late
    assert horde.n_steps == 600
    meta = scan(path).metadata
    assert "emulator" in meta["rig"]["description"] and "emulated" in meta["rig_config"]["json"]
    # the order in force changes only where a movement of the selected joint ended, or at a
    # press that left a joint still moving, and then it is the learned order of that step
    sig, ctl, pred = t[topics.SIGNALS], t[topics.CONTROL], t[topics.PREDICTIONS]
    act = np.array(
        [[s.activity.shoulder, s.activity.elbow, s.activity.wrist, s.activity.hand] for s in sig]
    )
    p = np.array(
        [
            [q.prediction.shoulder, q.prediction.elbow, q.prediction.wrist, q.prediction.hand]
            for q in pred
        ]
    )
    changes = 0
    for k in range(1, 600):
        prev = [JOINT[j] for j in ctl[k - 1].switching_order]
        now = [JOINT[j] for j in ctl[k].switching_order]
        sel = JOINT[ctl[k].selected_joint]
        # compare cyclic lists: the display rotates the list to the selected joint
        i = prev.index(now[0])
        if prev[i:] + prev[:i] == now:
            continue
        changes += 1
        before = JOINT[ctl[k - 1].selected_joint]
        ended = act[k - 1, sel] == 1.0 and act[k, sel] == 0.0
        pressed_away = ctl[k].switch_presses > 0 and act[k - 1, before] == 1.0
        assert ended or pressed_away, k
        if ended and not ctl[k].switch_presses:
            learned = switching_order(p[k], sel)
            assert now == [sel, *learned[:3]]
    assert changes > 0
    assert {m.mode for m in ctl} == {2}  # SWITCHING_MODE_ADAPTIVE


def test_injected_faults_are_recorded_and_unplugging_ends_cleanly(tmp_path):
    path = tmp_path / "trial-01.mcap"
    rig = RigConfig(
        servo_port="emulated",
        servo_faults="drop@1:2:1,checksum@1.5:3:1,overload@2:4:1,drop@2.5:1:100,unplug@4",
    )
    res = record_trial(RecordConfig(seed=4, duration_s=10.0), rig, path)
    assert res.device_error and "disconnected" in res.device_error
    assert res.reason.startswith("device failure")
    assert 195 <= res.steps <= 202  # the bus went at 4 s of rig time
    s = scan(path)
    assert s.complete and not s.damaged  # a finished, valid MCAP
    t = read_topics(path)
    faults = [e.text for e in t[topics.EVENTS] if e.kind == 7]  # TASK_EVENT_KIND_FAULT
    assert any("servo 4 (hand): overload" in f for f in faults)
    assert any("servo 1 (shoulder): no valid reply" in f for f in faults)
    assert "disconnected" in faults[-1]
    assert t[topics.EVENTS][-1].text == res.reason  # trial_end says why
    servos = t[topics.SERVOS]
    assert not servos[-1].bus.connected
    assert any(m.bus.retries for m in servos) and any(m.bus.timeouts for m in servos)
    assert any(m.bus.checksum_errors for m in servos)
    assert any(m.servos[3].error_bits == ax12.ERR_OVERLOAD for m in servos)
    # shoulder silent from 2.5 s: flagged not ok, the loop kept going at 50 Hz; nothing else
    # lost but what a busy host delayed
    late = late_notes(t)
    lost = [
        k
        for k, m in enumerate(servos[:-1])
        if not m.servos[0].ok and 1 not in late.get(m.step, set())
    ]
    assert lost and lost[0] in range(124, 130) and 20 < len(lost) < 100
    assert {sid for _, sid in lost_not_late({**t, topics.SERVOS: servos[:124]})} == set()
    assert len(t[topics.CONTROL]) == res.steps


def test_realtime_emulated_with_faults_keeps_its_rate(tmp_path):
    rig = RigConfig(
        servo_port="emulated",
        servo_faults="drop=0.01,checksum=0.01,overload@1:4:1",
        rt_priority=50 if os.geteuid() == 0 else 0,
    )
    cfg = RecordConfig(seed=5, duration_s=3.0, realtime=True)
    res = record_trial(cfg, rig, tmp_path / "t.mcap")
    # the schedule is absolute: no step starts before its time, however busy the host, and
    # the steps the host made late are counted as recorded
    assert res.steps == 150 and len(res.lateness_ns) == 150 and min(res.lateness_ns) >= 0
    t = read_topics(tmp_path / "t.mcap")
    ctl = t[topics.CONTROL]
    assert [m.timing.lateness_ns for m in ctl] == res.lateness_ns
    assert ctl[-1].timing.overruns == res.overruns
    assert sum(m.timing.lateness_ns + m.timing.compute_ns > topics.STEP_NS for m in ctl) == (
        res.overruns
    )
    faults = [e.text for e in t[topics.EVENTS] if e.kind == 7]
    assert "servo 4 (hand): overload" in faults and res.faults == len(faults)


def test_lateness_of_the_emulator_is_a_note_not_a_fault(tmp_path):
    # elbow: every try answered after the driver gave up (as a stalled host would);
    # wrist: every try dropped, a fault of the bus
    rig = RigConfig(servo_port="emulated", servo_faults="late@1:2:4,drop@2:3:4")
    res = record_trial(RecordConfig(seed=4, duration_s=3.0), rig, tmp_path / "t.mcap")
    t = read_topics(tmp_path / "t.mcap")
    faults = [(e.step, e.text) for e in t[topics.EVENTS] if e.kind == 7]
    assert [text for _, text in faults] == ["servo 3 (wrist): no valid reply"]
    assert faults[0][0] in range(99, 102) and res.faults == 1
    late = late_notes(t)
    assert any(2 in ids and k in range(49, 52) for k, ids in late.items())
    assert res.emulator_late >= 1
    assert lost_not_late(t) == [(faults[0][0], 3)]


def test_mtt_rig_refuses_what_cannot_run(tmp_path):
    mtt = RecordConfig(rig="mtt", realtime=True)
    with pytest.raises(ConfigError, match="servo-port"):
        record_trial(mtt, RigConfig(servo_port="emulated", emg="nidaq:Dev1/ai0:2"), tmp_path / "a")
    with pytest.raises(ConfigError, match="--emg"):
        record_trial(mtt, RigConfig(servo_port="/dev/ttyUSB0", force="none"), tmp_path / "a")
    with pytest.raises(ConfigError, match="real time"):
        record_trial(
            RecordConfig(rig="mtt"),
            RigConfig(servo_port="/dev/ttyUSB0", emg="lsl:x", force="none"),
            tmp_path / "a",
        )
    with pytest.raises(ConfigError, match="learner"):
        record_trial(RecordConfig(switching="adaptive"), RigConfig(), tmp_path / "a")
    assert not (tmp_path / "a").exists()


# -- synthetic EMG with known answers ------------------------------------------------------


def square_block(amplitudes_v: tuple[float, float, float], n: int = 40) -> np.ndarray:
    """A (3, n) block alternating +a / -a: its MAV is exactly a on each channel."""
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    return np.array(amplitudes_v)[:, None] * sign[None, :]


def test_switch_detection_on_synthetic_emg_gives_the_known_presses():
    c = ControlConfig()  # on 0.09 V, off 0.045 V, refractory 0.25 s
    # switch-channel amplitude per 20 ms step, and where a press must be detected
    levels = (
        [0.01] * 5
        + [0.2] * 4  # step 5 (t = 0.10 s): a press
        + [0.06] * 3  # above the off threshold: the same press goes on
        + [0.2] * 2  # still the same press: it was never released
        + [0.01] * 3  # step 14: released
        + [0.2]  # step 17 (t = 0.34 s): 0.24 s after the last press, refractory: ignored
        + [0.01]
        + [0.2]  # step 19 (t = 0.38 s): 0.28 s after it: a press
        + [0.01] * 20
        + [0.1, 0.1, 0.01]  # step 40: a press just above the on threshold
    )
    det = SwitchDetector(c)
    got = []
    for k, a in enumerate(levels):
        m = mav(square_block((0.0, 0.0, a)))
        assert m[2] == pytest.approx(a)
        if det.update(float(m[2]), k * 0.02):
            got.append(k)
    assert got == [5, 19, 40]


def test_proportional_mapping_on_synthetic_emg_gives_the_known_velocities():
    c = ControlConfig()  # threshold 0.03 V, gain 3 rad/s/V, max 1.6 rad/s
    cases = [
        ((0.13, 0.02), 1, 3.0 * 0.10),  # extensor drives the elbow up
        ((0.02, 0.25), 1, -3.0 * 0.22),  # flexor drives it down
        ((0.025, 0.02), 2, 0.0),  # both under the threshold
        ((0.9, 0.1), 0, 1.6),  # saturates
        ((0.13, 0.02), 3, 3.0 * 0.10),  # hand close: gain 1
        ((0.02, 0.13), 3, -3.0 * 0.10 * 250.0 / 400.0),  # hand open: 250/400
    ]
    for (ext, flex), joint, want in cases:
        m = mav(square_block((ext, flex, 0.0)))
        got = proportional_velocity(float(m[0]), float(m[1]), joint, c)
        assert got == pytest.approx(want, abs=1e-12), (ext, flex, joint)


class ScriptedEmg:
    """An EMG source playing a script of per-step amplitudes (square waves)."""

    channel_names = ("emg1_extensor", "emg2_flexor", "emg_switch")
    sample_rate_hz = 2000.0

    def __init__(self, script: list[tuple[float, float, float]]) -> None:
        self.script = script
        self.k = 0

    def start(self) -> None:
        self.k = 0

    def read(self, n: int) -> EmgBlock:
        a = self.script[min(self.k, len(self.script) - 1)]
        b = EmgBlock(square_block(a, n), self.k * n, 0)
        self.k += 1
        return b

    def stop(self) -> None:
        pass


class NoForce:
    def read(self) -> float:
        return 0.0


def test_loop_walks_the_list_and_drives_the_selected_joint(tmp_path):
    quiet = (0.01, 0.01, 0.01)
    script = (
        [quiet] * 5
        + [(0.13, 0.01, 0.01)] * 10  # steps 5-14: drive the elbow (selected first) up
        + [quiet] * 5
        + [(0.01, 0.01, 0.3)] * 3  # step 20: press -> wrist
        + [quiet] * 20
        + [(0.01, 0.01, 0.3)] * 3  # step 43: press -> hand
        + [(0.01, 0.25, 0.01)] * 10  # steps 46-55: open the hand
        + [quiet] * 10
    )
    cfg = RecordConfig(duration_s=len(script) * 0.02)
    world = SimWorld(SimConfig(), cfg.control, 0, 1)
    rec = Recorder(tmp_path / "s.mcap", metadata(cfg, "scripted"))
    loop = RigLoop(cfg, SimServoBus(world), ScriptedEmg(script), NoForce(), rec)
    shown = []
    loop.on_display = lambda sel, order, switched: shown.append((sel, order, switched))
    res = loop.run()
    rec.finish()
    assert res.presses == 2 and res.switches == 2
    ctl = read_topics(tmp_path / "s.mcap")[topics.CONTROL]
    sel = [JOINT[m.selected_joint] for m in ctl]
    assert sel[:20] == [1] * 20 and sel[20:43] == [2] * 23 and sel[43:] == [3] * 23
    assert [k for k, m in enumerate(ctl) if m.switch_presses] == [20, 43]
    v = np.array(
        [
            [
                m.commanded_velocity_rad_s.shoulder,
                m.commanded_velocity_rad_s.elbow,
                m.commanded_velocity_rad_s.wrist,
                m.commanded_velocity_rad_s.hand,
            ]
            for m in ctl
        ]
    )
    np.testing.assert_allclose(v[5:15, 1], 0.3)
    np.testing.assert_allclose(v[46:56, 3], -3.0 * 0.22 * 250 / 400)
    assert np.count_nonzero(v) == 20
    # the display callback saw the start and each switch, with the list from the selected
    assert shown == [(1, (1, 2, 3, 0), False), (2, (2, 3, 0, 1), True), (3, (3, 0, 1, 2), True)]


def test_frame_is_the_readings_decoded_column_by_column():
    """The frame builder's inline conversions give what the ax12 helpers and a numpy trace
    recurrence give, failed reads included."""
    from dynswitch.capture.devices.interfaces import ServoReading
    from dynswitch.capture.frame import FrameBuilder
    from dynswitch.schemas import catalogue

    rng = np.random.default_rng(3)
    fb = FrameBuilder()
    traces = np.zeros(4)
    last = None
    for step in range(200):
        readings = [
            ServoReading(
                j + 1,
                int(rng.integers(0, 1024)),
                int(rng.integers(0, 2048)),
                int(rng.integers(0, 2048)),
                int(rng.integers(90, 130)),
                int(rng.integers(20, 70)),
                bool(rng.random() < 0.5),
                512,
                60,
                ok=bool(step < 5 or rng.random() < 0.9),
            )  # fmt: skip
            for j in range(4)
        ]
        m = rng.random(3)
        raw, activity = fb.build(readings, 0.3, m, step % 4)
        used = [r if r.ok or last is None else last[j] for j, r in enumerate(readings)]
        want_act = np.array([1.0 if r.moving and (r.ok or last is None) else 0.0 for r in readings])
        traces = (1.0 - catalogue.ACTIVITY_TRACE_TAU) * traces + (
            catalogue.ACTIVITY_TRACE_TAU * want_act
        )
        for j, (name, r) in enumerate(zip(catalogue.JOINTS, used, strict=True)):
            col = {n: raw[catalogue.signal_index(f"{name}_{n}")] for n in
                   ("position", "velocity", "load", "voltage", "temperature", "control_state",
                    "activity_trace")}  # fmt: skip
            assert col["position"] == r.present_position
            assert col["velocity"] == ax12.decode_signed(r.present_speed)
            assert col["load"] == ax12.decode_signed(r.present_load)
            assert col["voltage"] == r.present_voltage / 10.0
            assert col["temperature"] == r.present_temperature
            assert col["control_state"] == (1.0 if j == step % 4 else 0.0)
            assert col["activity_trace"] == traces[j]
        np.testing.assert_array_equal(activity, want_act)
        assert raw[catalogue.signal_index("emg1_mav")] == m[0]
        if all(r.ok for r in readings):
            last = readings
