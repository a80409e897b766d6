"""Invariants of the simulated rig, read back from its recordings."""

import numpy as np
import pytest

from dynswitch.analysis import switching as sw
from dynswitch.capture import ax12
from dynswitch.capture.control import ControlConfig
from dynswitch.capture.sim import emg
from dynswitch.capture.sim.servo import POS_UNITS_PER_SPEED_UNIT
from dynswitch.capture.sim.world import servo_params
from dynswitch.replay.recording import load
from dynswitch.schemas import catalogue


@pytest.fixture(scope="module")
def trial(short_trial):
    return load(short_trial)


def test_positions_stay_within_joint_limits(trial):
    pos = trial.raw[:, :4]
    for j, name in enumerate(catalogue.JOINTS):
        lo, hi = catalogue.JOINT_LIMITS[name]
        # sensor noise is below one unit; a read can exceed the limit by at most that
        assert pos[:, j].min() >= lo - 2 and pos[:, j].max() <= hi + 2, name


def test_no_joint_teleports(trial):
    pos = trial.raw[:, :4]
    step = np.abs(np.diff(pos, axis=0)).max(axis=0)
    # AX-12 at full speed, 1023 units of 0.111 rpm, for one 20 ms step, plus read noise
    bound = ax12.MAX_SPEED_UNITS * POS_UNITS_PER_SPEED_UNIT * 0.02 + 6
    assert np.all(step < bound), step
    # and the user's movements are far slower than that
    assert np.all(step < 20), step


def test_only_the_selected_joint_is_commanded(trial):
    vel = trial.velocity
    moving_cmd = vel != 0.0
    for t in np.flatnonzero(moving_cmd.any(axis=1)):
        assert np.flatnonzero(moving_cmd[t]).tolist() == [trial.selected[t]]
    # non-selected joints hold their goal: their servo never moves on its own for long
    act = trial.activity
    sel = trial.selected
    for j in range(4):
        off = sel != j
        # a joint may coast a few steps after being deselected, never a movement's worth
        runs = sw.movements(np.where(off[:, None], act[:, [j]], 0), merge_steps=0)
        assert all(m.end - m.start < 15 for m in runs), (j, runs[:3])


def test_switch_presses_walk_the_fixed_list(trial):
    order = tuple(catalogue.JOINTS.index(j) for j in catalogue.EXPERT_ORDER)
    sel = trial.selected
    for t in np.flatnonzero(trial.presses > 0):
        if t == 0:
            continue
        want = sel[t - 1]
        for _ in range(trial.presses[t]):
            want = order[(order.index(want) + 1) % 4]
        assert sel[t] == want
    assert trial.presses.sum() >= 5


def test_emg_is_contiguous_at_2khz_in_blocks_of_40(trial):
    assert trial.emg_rate_hz == 2000.0
    assert trial.emg.shape == (3, 40 * trial.steps)
    first = trial.emg_first_index
    assert np.array_equal(first, np.arange(trial.steps) * 40)
    assert not trial.emg_gaps.any()


def test_emg_mav_drives_the_recorded_mav_signals(trial):
    blocks = trial.emg.reshape(3, trial.steps, 40)
    mav = np.abs(blocks).mean(axis=2).T  # (T, 3)
    cols = [catalogue.signal_index(n) for n in ("emg1_mav", "emg2_mav", "emg_switch_mav")]
    # EMG is stored as float32; the MAV was computed from float64 samples
    assert np.allclose(trial.raw[:, cols], mav, rtol=1e-5, atol=1e-7)


def test_emg_spectrum_is_band_limited():
    rng = np.random.default_rng(0)
    noise = emg.BandLimitedNoise(emg.EmgSynthConfig(), 1, rng).take(2**15)[0][0]
    spec = np.abs(np.fft.rfft(noise)) ** 2
    f = np.fft.rfftfreq(noise.size, 1 / 2000.0)
    # 20-450 Hz with a 10 Hz raised-cosine roll-off centred on each edge
    assert spec[(f >= 15) & (f <= 455)].sum() / spec.sum() > 0.9999
    assert spec[(f > 25) & (f < 445)].sum() / spec.sum() > 0.95
    assert spec[f < 10].sum() / spec.sum() < 1e-3
    assert spec[f > 460].sum() / spec.sum() < 1e-3


def test_normalised_signals_lie_in_unit_interval(trial):
    assert trial.signals.min() >= 0.0 and trial.signals.max() <= 1.0
    assert np.allclose(trial.signals, catalogue.normalise(trial.raw))


def test_activity_traces_follow_the_paper_recursion(trial):
    tau = catalogue.ACTIVITY_TRACE_TAU
    for j, name in enumerate(catalogue.JOINTS):
        col = catalogue.signal_index(f"{name}_activity_trace")
        tr = np.zeros(trial.steps)
        acc = 0.0
        for t in range(trial.steps):
            acc = (1 - tau) * acc + tau * trial.activity[t, j]
            tr[t] = acc
        assert np.allclose(trial.raw[:, col], tr)


def test_control_state_is_the_selected_joint(trial):
    for j, name in enumerate(catalogue.JOINTS):
        col = catalogue.signal_index(f"{name}_control_state")
        assert np.array_equal(trial.raw[:, col] == 1.0, trial.selected == j)


def test_grip_force_appears_only_while_a_ball_is_held(full_trials):
    tr = load(full_trials[0])
    force = tr.raw[:, catalogue.signal_index("hand_force")]
    assert force.max() > 1.0
    grasps = [e for e in tr.events if e[2] == "ball_grasped"]
    assert len(grasps) >= 5
    first_grasp = grasps[0][1]
    assert force[: max(first_grasp - 5, 1)].max() < 0.2


def test_full_trial_looks_like_the_papers(full_trials):
    for p in full_trials:
        tr = load(p)
        transferred = [e for e in tr.events if e[2] == "ball_transferred"]
        assert len(transferred) == 5
        assert 60 <= tr.duration_s <= 200
        cases = sw.switching_cases(sw.movements(tr.activity))
        assert 25 <= len(cases) <= 60, len(cases)


def test_servo_loads_follow_gravity(trial):
    # the elbow carries the forearm: its mean load is well away from zero, the shoulder's is not
    load_e = trial.raw[:, catalogue.signal_index("elbow_load")]
    load_s = trial.raw[:, catalogue.signal_index("shoulder_load")]
    assert abs(load_e.mean()) > 50
    assert abs(load_s.mean()) < 30
    params = servo_params()
    assert params[1].gravity_load > 0 and params[0].gravity_load == 0


def test_switch_detector_hysteresis_and_refractory():
    from dynswitch.capture.control import SwitchDetector

    d = SwitchDetector(ControlConfig(switch_on_v=0.1, switch_off_v=0.05, switch_refractory_s=0.25))
    seq = [0.0, 0.2, 0.2, 0.07, 0.2, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2]
    presses = [d.update(v, 0.02 * i) for i, v in enumerate(seq)]
    # press at 1; 0.07 stays above off so 4 is no new press; 6 is within the refractory time
    # of the press at 1 (0.1 s later); 14 (0.26 s after it) is a new press
    assert presses == [0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1]


def test_proportional_mapping_is_linear_above_threshold():
    from dynswitch.capture.control import proportional_velocity

    c = ControlConfig(threshold_v=0.03, gain_rad_s_per_v=3.0, max_velocity_rad_s=1.6)
    assert proportional_velocity(0.02, 0.01, 0, c) == 0.0
    assert proportional_velocity(0.13, 0.01, 0, c) == pytest.approx(0.3)
    assert proportional_velocity(0.01, 0.23, 1, c) == pytest.approx(-0.6)
    assert proportional_velocity(5.0, 0.0, 1, c) == 1.6
    # the hand opens at 250/400 of its closing gain (Sec. III-A)
    assert proportional_velocity(0.0, 0.13, 3, c) == pytest.approx(-0.3 * 250 / 400)
