import numpy as np
import pytest

from dynswitch.schemas import catalogue, signals_pb2


def test_table_one_has_32_signals_in_tile_coder_order():
    names = catalogue.SIGNAL_NAMES
    assert len(names) == 32
    assert names[:4] == ("shoulder_position", "elbow_position", "wrist_position", "hand_position")
    # per servo: velocity, load, voltage, temperature, in joint order
    assert names[4:8] == (
        "shoulder_velocity",
        "shoulder_load",
        "shoulder_voltage",
        "shoulder_temperature",
    )
    assert names[16:20] == ("hand_velocity", "hand_load", "hand_voltage", "hand_temperature")
    assert names[20:24] == ("hand_force", "emg_switch_mav", "emg1_mav", "emg2_mav")
    assert names[24] == "hand_control_state" and names[27] == "shoulder_control_state"
    assert names[28] == "hand_activity_trace" and names[31] == "shoulder_activity_trace"
    assert len(set(names)) == 32


def test_signal_set_fields_match_the_catalogue():
    fields = [f.name for f in signals_pb2.SignalSet.DESCRIPTOR.fields]
    assert tuple(fields) == catalogue.SIGNAL_NAMES
    assert all(f.type == f.TYPE_DOUBLE for f in signals_pb2.SignalSet.DESCRIPTOR.fields)


def test_normalise_maps_known_ranges_to_unit_interval_and_clips():
    lows = np.array([s.low for s in catalogue.SIGNALS])
    highs = np.array([s.high for s in catalogue.SIGNALS])
    assert np.all(highs > lows)
    assert np.allclose(catalogue.normalise(lows), 0.0)
    assert np.allclose(catalogue.normalise(highs), 1.0)
    assert np.allclose(catalogue.normalise((lows + highs) / 2), 0.5)
    assert np.all(catalogue.normalise(highs + 1e6) == 1.0)
    assert np.all(catalogue.normalise(lows - 1e6) == 0.0)
    s = catalogue.SIGNALS[0]
    assert s.normalise(s.low - 5) == 0.0 and s.normalise(s.high + 5) == 1.0


def test_parse_order_accepts_each_joint_once():
    assert catalogue.parse_order("elbow,wrist,hand,shoulder") == (1, 2, 3, 0)
    with pytest.raises(ValueError, match="unknown joint"):
        catalogue.parse_order("elbow,knee,hand,shoulder")
    with pytest.raises(ValueError, match="exactly once"):
        catalogue.parse_order("elbow,elbow,hand,shoulder")
