"""Invariants of the simulated rig, read back from its recordings."""

import numpy as np
import pytest

from dynswitch.analysis import switching as sw
from dynswitch.capture.control import ControlConfig, proportional_velocity
from dynswitch.capture.sim import emg
from dynswitch.capture.sim.servo import POS_UNITS_PER_SPEED_UNIT
from dynswitch.capture.sim.world import servo_params
from dynswitch.replay.recording import load
from dynswitch.schemas import ax12, catalogue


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


def _welch(x: np.ndarray, rate_hz: float = 2000.0, n: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Welch's PSD of (..., samples): Hann-windowed segments of ``n``, half overlapping."""
    win = np.hanning(n)
    starts = range(0, x.shape[-1] - n + 1, n // 2)
    segs = np.stack([x[..., s : s + n] for s in starts], axis=-2)
    segs = segs - segs.mean(axis=-1, keepdims=True)
    psd = (np.abs(np.fft.rfft(segs * win, axis=-1)) ** 2).mean(axis=-2)
    return np.fft.rfftfreq(n, 1.0 / rate_hz), psd


def _median_hz(f: np.ndarray, psd: np.ndarray) -> float:
    c = np.cumsum(psd)
    return float(f[np.searchsorted(c, c[-1] / 2)])


def _contraction(trial, channel: int) -> np.ndarray:
    """The channel's raw EMG over runs of at least 8 blocks in which its muscle contracts
    (block MAV above 0.05 V), joined run after run."""
    blocks = trial.emg[channel].reshape(trial.steps, 40)
    on = np.abs(blocks).mean(axis=1) > 0.05
    runs, start = [], None
    for t, v in enumerate(np.r_[on, False]):
        if v and start is None:
            start = t
        elif not v and start is not None:
            if t - start >= 8:
                runs.append(_welch(blocks[start:t].ravel())[1] * (t - start))
            start = None
    assert runs, "no contraction long enough"
    return np.sum(runs, axis=0)


def test_recorded_emg_has_a_forearms_spectrum_during_contraction(trial):
    """Median frequency 60-120 Hz and most power in 50-150 Hz (a flat 20-450 Hz band would
    hold under a quarter there), within the amplifier's band."""
    for ch in (0, 1, 2):
        psd = _contraction(trial, ch)
        f = _welch(np.zeros(256))[0]
        assert 60.0 <= _median_hz(f, psd) <= 120.0, ch
        share = psd[(f >= 50) & (f <= 150)].sum() / psd.sum()
        assert share > 0.5, (ch, share)
        assert psd[(f >= 15) & (f <= 500)].sum() / psd.sum() > 0.97, ch


def _synth(rng_seed: int = 0, **knobs) -> emg.EmgSynth:
    return emg.EmgSynth(emg.EmgSynthConfig(**knobs), 3, np.random.default_rng(rng_seed))


def _steady(synth: emg.EmgSynth, activation, seconds: float = 20.0) -> np.ndarray:
    """(3, samples) of EMG at a constant activation, after a second to settle."""
    out = [synth.block(np.asarray(activation), 40) for _ in range(int(seconds * 50) + 50)]
    return np.concatenate(out[50:], axis=1)


def test_electrodes_pick_up_their_neighbours_as_configured():
    cfg = emg.EmgSynthConfig()
    x = _steady(_synth(cocontraction=0.0), (0.6, 0.0, 0.0))
    for c in (1, 2):  # regression of the electrode on the extensor's: its crosstalk fraction
        slope = float(np.dot(x[c], x[0]) / np.dot(x[0], x[0]))
        assert abs(slope - cfg.crosstalk[c][0]) < 0.015, (c, slope)
    # with both control muscles equally active their channels correlate as the mixing says
    y = _steady(_synth(), (0.4, 0.4, 0.0))
    k = cfg.crosstalk[0][1]
    assert abs(np.corrcoef(y[0], y[1])[0, 1] - 2 * k / (1 + k * k)) < 0.03


def test_driving_one_control_muscle_co_contracts_its_antagonist():
    x = _steady(_synth(crosstalk=((1, 0, 0), (0, 1, 0), (0, 0, 1))), (0.5, 0.0, 0.0), 5.0)
    rms = np.sqrt((x * x).mean(axis=1))
    want = emg.EmgSynthConfig().cocontraction * 0.5 * 0.45
    assert abs(rms[1] - np.hypot(want, 0.004)) < 0.1 * want


def test_fatigue_lowers_the_median_frequency_and_raises_the_amplitude():
    fresh = _steady(_synth(1), (0.5, 0.0, 0.0), 10.0)[0]
    tired_synth = _synth(1)
    tired_synth.fatigue = 1.0
    tired = _steady(tired_synth, (0.5, 0.0, 0.0), 10.0)[0]
    f, p_fresh = _welch(fresh)
    p_tired = _welch(tired)[1]
    m_fresh, m_tired = _median_hz(f, p_fresh), _median_hz(f, p_tired)
    assert 60 <= m_fresh <= 120 and m_tired < 0.8 * m_fresh, (m_fresh, m_tired)
    rise = np.abs(tired).mean() / np.abs(fresh).mean()
    assert abs(rise - 1.5) < 0.05, rise


def test_mav_of_the_shaped_emg_is_the_mav_the_user_aims_for():
    """The simulated user asks for activation = MAV / full-activation MAV, where that MAV is
    full_activation_rms_v * sqrt(2/pi); the capture pipeline's 20 ms MAV gives it back."""
    from dynswitch.capture.emg import mav
    from dynswitch.schemas import topics

    full_mav = emg.EmgSynthConfig().full_activation_rms_v * np.sqrt(2 / np.pi)
    for a in (0.1, 0.3, 0.6, 0.9):
        synth = _synth(2)
        m = np.array([mav(synth.block(np.array([a, 0.01, 0.01]), topics.EMG_BLOCK)) for _ in
                      range(1500)])[50:]  # fmt: skip
        assert abs(m[:, 0].mean() / (a * full_mav) - 1.0) < 0.03, a
        # crosstalk and co-contraction leave the antagonist's MAV far below the agonist's, so
        # the controller (the stronger channel drives) never moves the joint backwards
        assert m[:, 1].mean() < 0.2 * m[:, 0].mean()
        v = [proportional_velocity(e, f, 0, ControlConfig()) for e, f, _ in m.tolist()]
        assert min(v) >= 0.0 and (a < 0.2 or min(v) > 0.0)


def test_mains_hum_and_artefacts_are_knobs():
    quiet = _steady(_synth(4, motion_artefact_v_per_rad_s=0.0, press_artefact_v=0.0), (0, 0, 0))
    f, p_quiet = _welch(quiet[0])
    hum = _steady(_synth(4, mains_rms_v=0.01, mains_hz=60.0), (0, 0, 0))
    p_hum = _welch(hum[0])[1]
    line = np.argmin(np.abs(f - 60.0))
    assert p_hum[line] > 100 * p_quiet[line]
    assert np.sqrt((hum[0] ** 2).mean()) == pytest.approx(np.hypot(0.01, 0.004), rel=0.05)
    # a fast-moving arm shakes the electrodes: power below 25 Hz rises
    synth = _synth(4)
    moving = np.concatenate([synth.block(np.zeros(3), 40, 2.0) for _ in range(500)], axis=1)
    p_moving = _welch(moving[0])[1]
    low = f < 25
    assert p_moving[low].sum() > 5 * p_quiet[low].sum()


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


def test_prefilled_emg_is_the_emg_drawn_when_needed_and_follows_a_later_fatigue():
    def run(prefill: bool, fatigue_at: int | None) -> np.ndarray:
        synth = _synth(5, segment_samples=4000)
        if prefill:
            synth.noise.prefill(10.0)
        out = []
        for k in range(400):
            if k == fatigue_at:
                synth.fatigue = 1.0
            out.append(synth.block(np.array([0.5, 0.0, 0.2]), 40))
        return np.concatenate(out, axis=1)

    np.testing.assert_array_equal(run(True, None), run(False, None))
    np.testing.assert_array_equal(run(True, 150), run(False, 150))
    assert not np.array_equal(run(True, 150)[:, 8000:], run(True, None)[:, 8000:])
