from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynswitch.capture import messages
from dynswitch.schemas import generate, signals_pb2, topics

SCHEMA_DIR = Path(generate.__file__).parent


def test_generated_modules_are_up_to_date(tmp_path):
    pytest.importorskip("grpc_tools")
    written = generate.generate(tmp_path)
    assert {p.name for p in written} == {p.stem + "_pb2.py" for p in generate.proto_sources()}
    for p in written:
        committed = SCHEMA_DIR / p.name
        assert committed.exists(), f"{p.name} is not committed"
        assert committed.read_text() == p.read_text(), (
            f"{p.name} is stale: run python -m dynswitch.schemas.generate"
        )


def test_every_topic_uses_the_versioned_package():
    for topic, cls in topics.MESSAGE_TYPES.items():
        assert cls.DESCRIPTOR.full_name.startswith("dynswitch.v1."), topic
        assert cls.DESCRIPTOR.file.name.startswith("dynswitch/v1/")


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=200, deadline=None)
@given(
    step=st.integers(0, 2**63 - 1),
    raw=st.lists(finite, min_size=32, max_size=32),
    norm=st.lists(st.floats(0, 1), min_size=32, max_size=32),
    act=st.lists(st.sampled_from([0.0, 1.0]), min_size=4, max_size=4),
    valid=st.booleans(),
    status=st.integers(0, 2**32 - 1),
)
def test_fast_signals_encoder_decodes_to_the_protobuf_message(step, raw, norm, act, valid, status):
    raw_a, norm_a, act_a = np.array(raw), np.array(norm), np.array(act)
    data = messages.signals_bytes(step, raw_a, norm_a, act_a, valid, status)
    decoded = signals_pb2.Signals()
    decoded.ParseFromString(data)
    assert decoded == messages.signals(step, raw_a, norm_a, act_a, valid, status)
    # and -0.0 / explicit zeros survive as values, not as missing fields
    assert decoded.raw.shoulder_position == raw[0]


regs = st.integers(0, 2**32 - 1)


@settings(max_examples=150, deadline=None)
@given(
    step=st.integers(0, 2**63 - 1),
    rows=st.lists(
        st.tuples(
            regs,
            regs,
            regs,
            regs,
            st.integers(0, 2047),
            st.integers(0, 2047),
            st.integers(0, 255),
            st.integers(0, 255),
            st.booleans(),
            regs,
            regs,
            st.booleans(),
        ),
        min_size=4,
        max_size=4,
    ),
    bus=st.tuples(regs, regs, regs, regs, st.booleans()),
)
def test_fast_servos_encoder_decodes_to_the_protobuf_message(step, rows, bus):
    from dynswitch.capture.devices.interfaces import ServoReading
    from dynswitch.schemas import servos_pb2

    readings = [
        ServoReading(
            r[0], r[4], r[5], r[1] % 2048, r[6], r[7], r[8], r[2], r[3], r[9], r[10], r[11]
        )
        for r in rows
    ]
    status = dict(
        zip(("errors", "retries", "timeouts", "checksum_errors", "connected"), bus, strict=True)
    )
    decoded = servos_pb2.Servos()
    decoded.ParseFromString(messages.servos_bytes(step, readings, status))
    assert decoded == messages.servos(step, readings, status)


@settings(max_examples=100, deadline=None)
@given(
    step=st.integers(0, 2**40),
    first=st.integers(0, 2**50),
    gap=st.integers(0, 2**30),
    n=st.integers(0, 60),
    seed=st.integers(0, 1000),
)
def test_fast_emg_encoder_decodes_to_the_protobuf_message(step, first, gap, n, seed):
    from dynswitch.schemas import emg_pb2

    samples = np.random.default_rng(seed).standard_normal((3, n))
    names = ("emg1_extensor", "emg2_flexor", "emg_switch")
    decoded = emg_pb2.EmgBlock()
    decoded.ParseFromString(messages.emg_block_bytes(step, samples, first, gap, 2000.0, names))
    assert decoded == messages.emg_block(step, samples, first, gap, 2000.0, names)


@settings(max_examples=150, deadline=None)
@given(
    step=st.integers(0, 2**63 - 1),
    selected=st.integers(0, 3),
    order=st.permutations([0, 1, 2, 3]),
    presses=st.integers(0, 2**32 - 1),
    switched=st.booleans(),
    vel=st.lists(finite, min_size=4, max_size=4),
    mode=st.sampled_from(["fixed", "adaptive"]),
    timing=st.tuples(
        st.integers(0, 2**63),
        st.integers(-(2**63), 2**63 - 1),
        st.integers(0, 2**63),
        st.integers(0, 2**32 - 1),
    ),
)
def test_fast_control_encoder_decodes_to_the_protobuf_message(
    step, selected, order, presses, switched, vel, mode, timing
):
    from dynswitch.schemas import control_pb2

    v = np.array(vel)
    args = (step, selected, tuple(order), presses, switched, v, mode, timing)
    decoded = control_pb2.Control()
    decoded.ParseFromString(messages.control_bytes(*args))
    assert decoded == messages.control(*args)


def test_the_mcap_layout_constants_are_the_specifications():
    """The writer and the scanner share one set of layout constants; they are the MCAP
    specification's, as the mcap library numbers them."""
    from mcap.opcode import Opcode

    from dynswitch.capture import mcap_writer
    from dynswitch.replay import scan
    from dynswitch.schemas import mcap_layout as layout

    for name in ("HEADER", "FOOTER", "SCHEMA", "CHANNEL", "MESSAGE", "CHUNK", "MESSAGE_INDEX"):
        assert getattr(layout, f"OP_{name}") == int(getattr(Opcode, name))
    for name in ("CHUNK_INDEX", "ATTACHMENT", "STATISTICS", "METADATA", "DATA_END"):
        assert getattr(layout, f"OP_{name}") == int(getattr(Opcode, name))
    assert layout.MAGIC == b"\x89MCAP0\r\n"
    assert mcap_writer.MAGIC is layout.MAGIC and scan.MAGIC is layout.MAGIC


def test_every_library_error_is_under_the_one_base():
    """The learner's error is a DynswitchError, so the command line turns it into one line
    like every other (it was a ValueError alone, caught by hand in three commands)."""
    from dynswitch.learn import LearnError
    from dynswitch.schemas.errors import ConfigError, DynswitchError

    assert issubclass(LearnError, ConfigError) and issubclass(LearnError, DynswitchError)
    assert issubclass(LearnError, ValueError)
