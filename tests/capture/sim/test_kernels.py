"""The compiled simulation kernels give the values of the Python written out in
tests/reference/."""

import dataclasses
import math

import numpy as np
import pytest
from reference.emg import ReferenceEmgSynth
from reference.frame import ReferenceFrameBuilder
from reference.servo import ReferenceServo

from dynswitch.capture.config import RecordConfig
from dynswitch.capture.control import ControlConfig
from dynswitch.capture.devices.interfaces import RowReadings, ServoReading, ServoReadings
from dynswitch.capture.emg import mav, mav_into
from dynswitch.capture.frame import FrameBuilder
from dynswitch.capture.sim.emg import EmgSynth, EmgSynthConfig
from dynswitch.capture.sim.servo import ServoBank, ServoParams, SimServo
from dynswitch.capture.sim.world import SimConfig, SimServoBus, SimWorld, servo_params
from dynswitch.schemas import catalogue

LOW = np.array([s.low for s in catalogue.SIGNALS])
HIGH = np.array([s.high for s in catalogue.SIGNALS])


def _drive(seed: int, steps: int = 3000) -> list[tuple]:
    """A random schedule of what the world and the bus do to four servos, step by step:
    commands (some out of range, some speed 0), obstacles, payload, grip load, supply
    voltage, torque dropped and restored, angle limits changed, and reads."""
    rng = np.random.default_rng(seed)
    plan = []
    for k in range(steps):
        goals = rng.integers(-40, 1070, 4).tolist() if rng.random() < 0.1 else None
        speeds = rng.integers(-5, 1100, 4).tolist() if goals is not None else None
        above = float(rng.uniform(400, 700)) if rng.random() < 0.3 else None
        below = float(rng.uniform(200, 500)) if rng.random() < 0.1 else None
        payload = bool(rng.random() < 0.4)
        extra = float(rng.normal(0, 60)) if rng.random() < 0.3 else 0.0
        supply = float(rng.uniform(10.5, 12.5))
        torque = None if rng.random() > 0.02 else bool(rng.random() < 0.5)
        limits = None if rng.random() > 0.01 else (int(rng.integers(0, 300)), 1023)
        dt = 0.02 if k % 97 else float(rng.uniform(0.001, 0.2))
        plan.append((goals, speeds, above, below, payload, extra, supply, torque, limits, dt))
    return plan


STATE = ("position", "velocity", "load", "temperature_c", "voltage_v", "goal_position",
         "moving_speed", "torque_enabled", "moving")  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1, 7, 123])
def test_servo_bank_steps_and_reads_as_the_python_reference(seed):
    params = servo_params()
    start_rng = np.random.default_rng(seed + 1000)
    start = [float(round(x)) for x in start_rng.uniform(350, 680, 4)]
    temps = start_rng.uniform(30, 40, 4).tolist()
    bank = ServoBank(params, start, temps, np.random.default_rng(seed))
    ref_rng = np.random.default_rng(seed)  # shared by the four, as in the world
    ref = [ReferenceServo(p, start[j], temps[j], ref_rng) for j, p in enumerate(params)]
    reads = 0
    for goals, speeds, above, below, payload, extra, supply, torque, limits, dt in _drive(seed):
        if goals is not None:
            bank.command(goals, speeds)
            for s, g, v in zip(ref, goals, speeds, strict=True):
                s.command(g, v)
        for j, s in enumerate(ref):
            view = bank.servos[j]
            for obj in (s, view):
                obj.block_above = above if j == 3 else None
                obj.block_below = below if j == 0 else None
                obj.holding_payload = payload and j in (1, 2)
                obj.extra_load = extra if j == 3 else 0.0
                if torque is not None and j == 2:
                    obj.torque_enabled = torque
                if limits is not None and j == 1:
                    obj.cw_limit, obj.ccw_limit = limits
                obj.voltage_v = supply
        bank.step(dt, 24.0)
        for s in ref:
            s.step(dt, 24.0)
        got = [row[1:7] for row in bank.read().tolist()]
        want = [list(s.read_state()) for s in ref]
        assert got == want
        reads += 1
        for j, s in enumerate(ref):
            view = bank.servos[j]
            for name in STATE:
                a, b = getattr(view, name), getattr(s, name)
                assert a == b and type(a) is type(b), (seed, reads, j, name)
    assert reads == 3000


def test_supply_voltage_is_set_by_the_bank_step_before_the_physics():
    params = servo_params()
    bank = ServoBank(params, [400.0] * 4, [30.0] * 4, np.random.default_rng(3))
    ref = [ReferenceServo(p, 400.0, 30.0, np.random.default_rng(3)) for p in params]
    bank.command([700] * 4, [300] * 4)
    for s in ref:
        s.command(700, 300)
    for _ in range(50):
        bank.step(0.02, 24.0, 11.3)
        for s in ref:
            s.voltage_v = 11.3
            s.step(0.02, 24.0)
    for j, s in enumerate(ref):
        assert bank.f[j].tolist()[:5] == [s.position, s.velocity, s.load, s.temperature_c, 11.3]


def test_a_bank_stepped_and_read_in_one_call_is_stepped_then_read():
    """Over refills of the noise ring (3 draws a read, blocks of NOISE_BLOCK), with goals
    that move and a supply that sags: the same rows, state and draws as step() then read()."""
    params = servo_params()
    a, b = (ServoBank(params, [400.0] * 4, [30.0] * 4, np.random.default_rng(8)) for _ in "ab")
    rng = np.random.default_rng(9)
    for k in range(3000):
        goals = rng.integers(0, 1024, 4).tolist()
        speeds = rng.integers(0, 300, 4).tolist()
        supply = 12.0 - 0.3 * rng.random()
        a.command(goals, speeds)
        b.command(goals, speeds)
        rows = a.step_and_read(0.02, 24.0, supply)
        b.step(0.02, 24.0, supply)
        assert rows.tolist() == b.read().tolist(), k
        assert np.array_equal(a.f, b.f, equal_nan=True) and a.taken.tolist() == b.taken.tolist()


def test_the_simulated_bus_reads_what_the_world_read_as_it_stepped():
    world = SimWorld(SimConfig(), ControlConfig(), 3, 1)
    bus = SimServoBus(world)
    other = SimWorld(SimConfig(), ControlConfig(), 3, 1)
    assert bus.read().rows.tolist() == other.bank.read().tolist()  # before any step
    for _ in range(200):
        world.advance(0.02)
        other.advance(0.02)
        assert bus.read().rows.tolist() == other.bank.read().tolist()
        assert world.rows_read is None  # taken


def test_a_servo_of_its_own_reads_one_servo_at_a_time_as_the_reference():
    p = ServoParams(1, 0, 1023)
    own = SimServo(p, 512.0, 30.0, np.random.default_rng(5))
    ref = ReferenceServo(p, 512.0, 30.0, np.random.default_rng(5))
    for k in range(5000):  # past the first blocks of noise (4096 draws, three a read)
        if k % 40 == 0:
            own.command(100 + 7 * k % 900, 50 + k % 400)
            ref.command(100 + 7 * k % 900, 50 + k % 400)
        own.step(0.02, 24.0)
        ref.step(0.02, 24.0)
        assert own.read_state() == ref.read_state()
    assert math.isclose(own.temperature_c, ref.temperature_c, rel_tol=0, abs_tol=0)


def test_a_servo_of_its_own_needs_a_generator():
    with pytest.raises(ValueError, match="generator"):
        SimServo(ServoParams(1, 0, 1023), 512.0, 30.0)


@pytest.mark.parametrize("seed", [0, 3, 11])
def test_frame_kernel_gives_the_python_frame_normalised_and_clipped(seed):
    """Random registers (failed reads, the direction bits, values out of range), force
    and MAVs: the compiled frame gives the reference's
    raw values, activity and traces, catalogue.normalise's values and the loop's old
    out-of-range test, value for value."""
    rng = np.random.default_rng(seed)
    fb, ref = FrameBuilder(), ReferenceFrameBuilder()
    for step in range(3000):
        readings = [
            ServoReading(
                j + 1,
                int(rng.integers(0, 1024)),
                int(rng.integers(0, 2048)),
                int(rng.integers(0, 2048)),
                int(rng.integers(40, 200)),
                int(rng.integers(0, 100)),
                bool(rng.random() < 0.5),
                int(rng.integers(0, 1024)),
                int(rng.integers(0, 1024)),
                int(rng.integers(0, 3)),
                0,
                bool(step < 3 or rng.random() < 0.9),
            )  # fmt: skip
            for j in range(4)
        ]
        force = float(rng.uniform(-0.5, 6.0))
        m = rng.uniform(-0.01, 0.4, 3) if step % 2 else rng.uniform(0, 0.3, 3).tolist()
        sel = int(rng.integers(0, 4))
        if rng.random() < 0.5:  # as the simulated bus hands them over: with their array
            readings = ServoReadings(readings)
            readings.rows = np.array(readings, dtype=np.int64)
        raw, norm, act, clipped = fb.build_all(readings, force, m, sel)
        want_raw, want_act = ref.build(readings, force, m, sel)
        assert raw.tolist() == want_raw.tolist()
        assert act.tolist() == want_act.tolist()
        want_norm = catalogue.normalise(want_raw)
        assert np.array_equal(norm, want_norm, equal_nan=True)
        assert clipped == bool(((want_raw < LOW) | (want_raw > HIGH)).any())
        assert fb.traces.tolist() == ref.traces.tolist()


def test_the_simulated_bus_hands_over_its_readings_with_their_array():
    c = RecordConfig(seed=2)
    world = SimWorld(c.sim, c.control, 2, 1)
    bus = SimServoBus(world)
    for _ in range(50):
        bus.command([600, 600, 450, 500], [200, 200, 200, 200])
        world.advance(0.02)
        readings = bus.read()
        assert readings.rows.tolist() == [list(r) for r in readings]
        assert [type(r.moving) for r in readings] == [bool] * 4


def test_bank_commands_are_clipped_and_truncated_as_a_servo_of_its_own_does():
    params = servo_params()
    bank = ServoBank(params, [500.0] * 4, [30.0] * 4, np.random.default_rng(0))
    own = [SimServo(p, 500.0, 30.0, np.random.default_rng(0)) for p in params]
    for goals, speeds in (
        ([-5, 1024, 512, 3000], [0, -1, 2000, 1023]),
        ([10.7, 1022.9, -0.5, 1023.5], [99.9, 1.2, 0.0, 5000.0]),
        ([0, 1023, 1, 1022], [1, 1023, 0, 512]),
    ):
        bank.command(goals, speeds)
        for s, g, v in zip(own, goals, speeds, strict=True):
            s.command(g, v)
        assert bank.r[:, :2].tolist() == [[s.goal_position, s.moving_speed] for s in own]
    with pytest.raises(ValueError, match="each of the 4"):
        bank.command([1, 2, 3], [1, 2, 3])


@pytest.mark.parametrize(
    "seed, config",
    [
        (0, EmgSynthConfig()),
        (5, EmgSynthConfig(fatigue=0.4, mains_rms_v=0.01, cocontraction=0.3)),
        (9, EmgSynthConfig(press_artefact_v=0.05, motion_artefact_v_per_rad_s=0.03)),
    ],
)
def test_emg_blocks_are_the_python_synths(seed, config):
    """Activations in and out of [0, 1] (NaN too), presses, arm speeds, a fatigue that
    changes and blocks of other lengths: the compiled coefficients give the Python synth's
    volts, sample for sample."""
    fast = EmgSynth(config, 3, np.random.default_rng(seed))
    ref = ReferenceEmgSynth(config, 3, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 100)
    for k in range(3000):
        act = rng.uniform(-0.2, 1.2, 3)
        if rng.random() < 0.01:
            act[int(rng.integers(3))] = np.nan
        act = act.tolist() if k % 3 else act  # the user gives a list; arrays are accepted
        speed = float(rng.uniform(0, 6)) if rng.random() < 0.5 else 0.0
        n = 40 if k % 50 else int(rng.integers(1, 120))
        if k % 700 == 699:
            fast.fatigue = ref.fatigue = float(rng.uniform(0, 1))
        a, b = fast.block(act, n, speed), ref.block(act, n, speed)
        assert np.array_equal(a, b, equal_nan=True), k
        assert np.array_equal(fast.mav, ref.mav, equal_nan=True), k  # numpy's mean, exactly


def test_row_readings_are_the_readings_of_their_rows_made_when_looked_at():
    rows = np.array(
        [[1, 500, 1030, 20, 121, 37, 1, 510, 60, 0, 0, 1],
         [2, 600, 3, 1040, 120, 40, 0, 600, 0, 4, 1, 0]],
        dtype=np.int64,
    )  # fmt: skip
    readings = RowReadings(rows, fault_free=False)
    assert readings._items is None  # nothing made yet
    assert readings.positions == [500, 600]
    assert len(readings) == 2
    want = [
        ServoReading(1, 500, 1030, 20, 121, 37, True, 510, 60, 0, 0, True),
        ServoReading(2, 600, 3, 1040, 120, 40, False, 600, 0, 4, 1, False),
    ]
    assert list(readings) == want
    assert readings[1] == want[1] and readings[-1].error_bits == 4
    assert [type(r.ok) for r in readings] == [bool, bool]
    assert [r._replace(ok=False).ok for r in readings] == [False, False]
    assert readings == want and not readings.fault_free


@pytest.mark.parametrize("seed", [0, 1])
def test_mav_kernel_gives_numpys_mean_absolute_value_bit_for_bit(seed):
    # the plain reference: numpy's mean of the absolute values, as the loop computed it
    rng = np.random.default_rng(seed)
    kernel = mav_into
    for n in [*range(1, 140), 40, 40, 40]:
        x = rng.standard_normal((3, n)) * rng.uniform(1e-6, 2.0, (3, 1))
        want = np.abs(x).mean(axis=1)
        assert mav(x).tolist() == want.tolist()
        if 8 <= n <= 128:
            out = np.empty(3)
            kernel(x, out)  # the compiled sum itself, not numpy's fallback
            assert out.tolist() == want.tolist()
    # blocks the kernel does not take (float32, strided) give numpy's values too
    x32 = rng.standard_normal((3, 40)).astype(np.float32)
    assert mav(x32).tolist() == np.abs(x32).mean(axis=1).tolist()
    strided = rng.standard_normal((3, 80))[:, ::2]
    assert mav(strided).tolist() == np.abs(strided).mean(axis=1).tolist()


def test_the_emg_follows_the_users_fatigue_rounded_to_two_decimals_every_block():
    # a user who tires fast crosses a rounding boundary every few steps
    base = RecordConfig(seed=4)
    user = dataclasses.replace(base.sim.user, fatigue_per_min=3.0)
    sim = dataclasses.replace(base.sim, user=user)
    world = SimWorld(sim, base.control, 4, 2)
    seen = set()
    for _ in range(1500):
        world.emg_block(40)
        assert world.emg.fatigue == round(world.user.fatigue, 2)
        seen.add(world.emg.fatigue)
        world.advance(0.02)
    assert len(seen) > 50  # many values, up to full fatigue
    assert max(seen) == 1.0
