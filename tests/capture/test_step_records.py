"""The recorder's batch encoder of the four per-step topics against the per-message path."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dynswitch.capture import messages
from dynswitch.capture.devices.interfaces import RowReadings, ServoReading
from dynswitch.capture.recorder import Recorder
from dynswitch.capture.step_records import StepRecords
from dynswitch.schemas import control_pb2, emg_pb2, servos_pb2, signals_pb2, topics

NAMES = ("emg1_extensor", "emg2_flexor", "emg_switch")
T0 = 1_341_100_800_000_000_000


def _wide_int(rng: np.random.Generator, bits: int) -> int:
    """A non-negative int of up to ``bits`` bits, its length drawn too (every varint width)."""
    return int(rng.integers(0, 2 ** int(rng.integers(0, bits + 1)), dtype=np.uint64))


def _step_values(rng: np.random.Generator, step: int, varied: bool) -> dict:
    """One step's values as the loop hands them over; ``varied``: every field at random
    (varints of every width, negative lateness), else the simulated rig's usual values."""
    raw = rng.standard_normal(32) * 100.0
    if varied:
        raw[rng.integers(0, 32)] = -0.0
    norm = rng.random(32)
    act = rng.integers(0, 2, 4).astype(float)
    readings = [
        ServoReading(
            int(rng.integers(0, 2**32)) if varied else j + 1,
            int(rng.integers(0, 1024)),
            int(rng.integers(0, 2048)),
            int(rng.integers(0, 2048)),
            int(rng.integers(0, 256)),
            int(rng.integers(0, 256)),
            bool(rng.integers(0, 2)),
            int(rng.integers(0, 1024)),
            int(rng.integers(0, 1024)),
            _wide_int(rng, 32) if varied else 0,
            _wide_int(rng, 32) if varied else 0,
            bool(rng.integers(0, 2)) if varied else True,
        )
        for j in range(4)
    ]
    bus = {"errors": 0, "retries": 0, "timeouts": 0, "checksum_errors": 0}
    if varied and rng.random() < 0.5:
        bus = {
            "errors": _wide_int(rng, 32),
            "retries": _wide_int(rng, 32),
            "timeouts": _wide_int(rng, 32),
            "checksum_errors": _wide_int(rng, 32),
            "connected": int(rng.integers(0, 2)),
            "servo_errors": 3,
        }
    samples = rng.standard_normal((3, 40)) * 0.1
    lateness = int(rng.integers(-(2**40), 2**40)) if varied else 0
    timing = (
        _wide_int(rng, 63) if varied else 20_000_000,
        lateness,
        _wide_int(rng, 63) if varied else 0,
        _wide_int(rng, 32) if varied else 0,
    )
    return {
        "step": step,
        "signals": (raw, norm, act, bool(rng.integers(0, 2)), _wide_int(rng, 32) if varied else 0),
        "readings": readings,
        "bus": bus,
        "emg": (
            samples,
            _wide_int(rng, 60) if varied else 40 * step,
            _wide_int(rng, 40) if varied else 0,
            2000.0,
            NAMES,
        ),
        "control": (
            int(rng.integers(0, 4)),
            tuple(int(j) for j in rng.permutation(4)),
            _wide_int(rng, 32) if varied else int(rng.integers(0, 2)),
            bool(rng.integers(0, 2)),
            [float(v) for v in rng.standard_normal(4)],
            "adaptive" if rng.integers(0, 2) else "fixed",
            timing,
        ),
    }


def _write_per_message(rec: Recorder, t: int, v: dict) -> None:
    """The four messages through the per-message encoders, as the loop wrote them before."""
    step = v["step"]
    rec.write_bytes(topics.SIGNALS, messages.signals_bytes(step, *v["signals"]), t, t)
    rec.write_bytes(topics.SERVOS, messages.servos_bytes(step, v["readings"], v["bus"]), t, t)
    samples, first, gap, rate, names = v["emg"]
    rec.write_bytes(
        topics.EMG, messages.emg_block_bytes(step, samples, first, gap, rate, names), t, t
    )
    rec.write_bytes(topics.CONTROL, messages.control_bytes(step, *v["control"]), t, t)


def _record(path, rows, batched: bool, observed: list | None = None) -> bytes:
    observer = None if observed is None else (lambda *m: observed.append(m))
    with Recorder(path, {"dynswitch": {"seed": "7"}}, observer=observer) as rec:
        for t, v, event in rows:
            if batched:
                rec.write_step(
                    t, t, v["step"], v["signals"], v["readings"], v["bus"], v["emg"], v["control"]
                )
            else:
                _write_per_message(rec, t, v)
            if event:
                # on the events topic, or (every other one) on a topic of the steps', whose
                # sequence numbers then go on from the steps kept
                topic = topics.SERVOS if v["step"] % 2 else topics.EVENTS
                rec.write(topic, messages.event(v["step"], "note", text=event), t, t)
    return path.read_bytes()


def _rows(seed: int, n: int, varied: bool, events: float, as_rows: bool = False) -> list:
    """``as_rows``: the readings as the simulated bus hands them over (an int64 array of
    rows), so the recorder keeps the step's arrays in one compiled call."""
    rng = np.random.default_rng(seed)
    first = int(rng.integers(0, 20_000))  # step numbers across the varint widths
    rows = []
    for k in range(n):
        step = first + k
        event = f"event {k}" if rng.random() < events else ""
        v = _step_values(rng, step, varied)
        if as_rows:
            v["readings"] = RowReadings(
                np.array(v["readings"], dtype=np.int64), fault_free=not varied
            )
        rows.append((T0 + step * topics.STEP_NS, v, event))
    return rows


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 130),
    varied=st.booleans(),
    events=st.sampled_from([0.0, 0.05, 0.5]),
    as_rows=st.booleans(),
)
def test_batched_steps_make_the_same_file_as_the_per_message_encoders(
    tmp_path_factory, seed, n, varied, events, as_rows
):
    d = tmp_path_factory.mktemp("rec")
    rows = _rows(seed, n, varied, events, as_rows)  # 130 steps: chunks close at 1 s of log time
    assert _record(d / "batched.mcap", rows, True) == _record(d / "each.mcap", rows, False)


def test_the_observer_sees_the_same_messages_as_they_are_written(tmp_path):
    rows = _rows(3, 120, True, 0.1)
    seen_batched: list = []
    seen_each: list = []
    a = _record(tmp_path / "a.mcap", rows, True, seen_batched)
    b = _record(tmp_path / "b.mcap", rows, False, seen_each)
    assert a == b
    assert seen_batched == seen_each and len(seen_each) > 4 * 120
    # an observer attached while steps are kept (before the first chunk closes) sees them too
    quiet = _rows(4, 120, True, 0.0)
    seen_each = []
    expected = _record(tmp_path / "d.mcap", quiet, False, seen_each)
    seen_late: list = []
    with Recorder(tmp_path / "c.mcap", {"dynswitch": {"seed": "7"}}) as rec:
        for k, (t, v, _event) in enumerate(quiet):
            if k == 20:
                rec.observer = lambda *m: seen_late.append(m)
            rec.write_step(
                t, t, v["step"], v["signals"], v["readings"], v["bus"], v["emg"], v["control"]
            )
    assert (tmp_path / "c.mcap").read_bytes() == expected
    assert seen_late == seen_each


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 20))
def test_batched_messages_decode_to_what_the_protobuf_runtime_builds(seed, n):
    rng = np.random.default_rng(seed)
    values = [_step_values(rng, int(rng.integers(0, 2**40)), True) for _ in range(n)]
    batch = StepRecords((1, 2, 3, 4))
    for k, v in enumerate(values):
        bus = v["bus"]
        bus_values = (
            bus.get("errors", 0), bus.get("retries", 0), bus.get("timeouts", 0),
            bus.get("checksum_errors", 0), 1 if bus.get("connected", 1) else 0,
        )  # fmt: skip
        assert batch.add(
            (k, k, k, k), T0 + k, T0 + k, v["step"], v["signals"], v["readings"], bus_values,
            v["emg"], v["control"],
        )  # fmt: skip
    enc = batch.take()
    assert enc is not None and batch.take() is None
    types = (signals_pb2.Signals, servos_pb2.Servos, emg_pb2.EmgBlock, control_pb2.Control)
    got = [[], [], [], []]
    for k, start, end, _row in enc.messages():
        m = types[k]()
        m.ParseFromString(enc.data[start:end])
        got[k].append(m)
    for v, sig, srv, emg, ctl in zip(values, *got, strict=True):
        step = v["step"]
        raw, norm, act, valid, status = v["signals"]
        assert sig == messages.signals(step, raw, norm, act, valid, status)
        assert srv == messages.servos(step, v["readings"], v["bus"])
        samples, first, gap, rate, names = v["emg"]
        assert emg == messages.emg_block(step, samples, first, gap, rate, names)
        assert ctl == messages.control(step, *v["control"])
    np.testing.assert_array_equal(enc.log_times, T0 + np.arange(n))


def test_a_step_of_another_shape_is_kept_apart():
    rng = np.random.default_rng(0)
    batch = StepRecords((1, 2, 3, 4))
    v = _step_values(rng, 5, False)
    args = ((0, 0, 0, 0), T0, T0, 5, v["signals"], v["readings"], (0, 0, 0, 0, 1), v["emg"])
    assert batch.add(*args, v["control"])
    samples = np.zeros((3, 20))
    other = (samples, 200, 0, 2000.0, NAMES)
    assert not batch.add(*args[:-1], other, v["control"])
    assert batch.n == 1
