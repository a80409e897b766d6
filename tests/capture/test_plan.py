"""What `record` is asked for, as configurations: which path records, and the trials."""

import dataclasses
from pathlib import Path

import pytest

from dynswitch.capture.config import AutonomousConfig, RecordConfig
from dynswitch.capture.plan import RigOptions, trial_configs
from dynswitch.capture.sim import subjects
from dynswitch.capture.sim.world import SimConfig
from dynswitch.schemas.errors import ConfigError


def test_the_default_simulation_needs_no_rig_path():
    assert not RigOptions().needs_rig_path("sim")
    # turning off what is off by default asks for nothing more
    assert not RigOptions(learn=False, status=False, force_sensor="sim").needs_rig_path("sim")
    assert RigOptions().needs_rig_path("mtt")


@pytest.mark.parametrize(
    "change",
    [
        {"servo_port": "emulated"},
        {"emg": "lsl:arm"},
        {"force_sensor": "none"},
        {"switching": "adaptive"},
        {"auto_threshold": 0.2},
        {"auto_dwell_s": 0.3},
        {"learn": True},
        {"state_in": Path("s.npz")},
        {"state_out": Path("s.npz")},
        {"servo_faults": "drop=0.1"},
        {"status": True},
        {"chime": True},
    ],
)
def test_every_rig_option_asks_for_the_rig_path(change):
    assert RigOptions(**change).needs_rig_path("sim")


def test_the_learner_runs_when_switching_or_a_state_needs_it():
    assert not RigOptions().learns()
    assert RigOptions(switching="autonomous").learns()
    assert RigOptions(state_out=Path("s.npz")).learns()
    with pytest.raises(ConfigError, match="needs the online learner"):
        RigOptions(switching="adaptive", learn=False).learns()
    assert RigOptions(auto_threshold=0.3).autonomous() == AutonomousConfig(0.3, 0.2)


def test_trial_configs_are_the_recorders_trials():
    """The simulated subject's profile and the fsync interval, as `record` built them."""
    s = subjects.profile("varied")
    got = trial_configs(
        rig="sim", seed=7, first_trial=3, trials=2, subject=s, subject_name=s.name,
        session="lab", duration_s=None, order=("elbow", "wrist", "hand", "shoulder"),
        realtime=False,
    )  # fmt: skip
    sim = dataclasses.replace(SimConfig(), user=s.user, subject_seed=s.seed)
    assert got == [
        RecordConfig(seed=7, trial=t, subject=s.name, session="lab", sim=sim) for t in (3, 4)
    ]
    real = trial_configs(
        rig="mtt", seed=1, first_trial=1, trials=1, subject=None, subject_name="P01",
        session="s", duration_s=60.0, order=("elbow", "wrist", "hand", "shoulder"),
        realtime=True, switching="adaptive",
    )  # fmt: skip
    assert real[0].subject == "P01" and real[0].sim == SimConfig()
    assert real[0].fsync_interval_s == 0.0 and real[0].switching == "adaptive"
