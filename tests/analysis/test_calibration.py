"""The simulated subject against the paper's statistics, measured from recorded files, and the
paper's case definition (movements the user made)."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from dynswitch.analysis import calibration as cal
from dynswitch.analysis import switching as sw
from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trials
from dynswitch.capture.sim import subjects
from dynswitch.capture.sim.user import UserConfig
from dynswitch.capture.sim.world import SimConfig
from dynswitch.cli import main
from dynswitch.replay.recording import load
from dynswitch.schemas.errors import ConfigError


def _cases(paths):
    out = []
    for p in paths:
        t = load(p)
        out.append(cal.trial_cases(t.activity, t.velocity, t.order_in_force, t.duration_s))
    return out


@pytest.fixture(scope="module")
def expert_trials(tmp_path_factory):
    """Ten trials of the default subject under the expert order, as `reproduce` records them."""
    out = tmp_path_factory.mktemp("calibration")
    record_sim_trials([RecordConfig(seed=7, trial=i + 1) for i in range(10)], out, jobs=2)
    return _cases(sorted(out.glob("trial-*.mcap")))


def test_default_subject_meets_the_papers_statistics(expert_trials):
    measured = cal.measure(expert_trials)
    missed = {
        k: (round(measured[k], 3), t.value, t.tolerance)
        for k, t in cal.TARGETS.items()
        if not t.holds(measured[k])
    }
    assert not missed, missed
    rep = cal.report(expert_trials)
    assert len(rep["transition_s_by_presses"]) == 3
    assert rep["targets"]["transition_s_by_presses"] == [1.09, 1.75, 2.21]


def test_no_startup_case_is_counted(expert_trials):
    for t in expert_trials:
        # every case starts from a movement the user commanded, after the trial began
        assert all(c.decision > 0 for c in t.cases)
    excluded = cal.excluded_runs(expert_trials)
    assert set(excluded) == {"startup", "uncommanded"}
    # the settled servos leave (almost) nothing to exclude at the start of a trial
    assert excluded["startup"] <= 2


def test_user_movements_leave_out_runs_nobody_commanded():
    T = 60
    act = np.zeros((T, 4))
    cmd = np.zeros((T, 4))
    act[0:4, 2] = 1  # the wrist settles before anyone drives: startup
    act[10:20, 1] = 1  # the elbow, driven by the user
    cmd[9:19, 1] = 0.5
    act[15:18, 3] = 1  # the hand jolted while the elbow moved: uncommanded
    act[30:40, 0] = 1  # the shoulder, driven
    cmd[29:39, 0] = -0.4
    moves, excluded = sw.user_movements(act, cmd)
    assert [(m.joint, m.start, m.end) for m in moves] == [(1, 10, 19), (0, 30, 39)]
    assert excluded == {"startup": 1, "uncommanded": 1}
    cases = sw.switching_cases(moves)
    assert [(c.current, c.next, c.decision) for c in cases] == [(1, 0, 19)]


def test_presses_needed_come_from_the_list_in_force():
    T = 40
    act = np.zeros((T, 4))
    cmd = np.zeros((T, 4))
    act[2:8, 1] = 1
    cmd[2:8, 1] = 1
    act[20:30, 3] = 1
    cmd[20:30, 3] = 1
    order = np.tile(np.array([1, 2, 3, 0]), (T, 1))  # elbow, wrist, hand, shoulder
    tc = cal.trial_cases(act, cmd, order, T * 0.02)
    assert tc.presses_needed == [2]  # elbow -> hand is two presses on this list
    m = cal.measure([tc])
    assert m["transition_2_presses_s"] == pytest.approx((20 - 7) * 0.02)
    assert m["press_share_2"] == 1.0


def test_regular_subject_has_no_random_variety(tmp_path):
    """Variability 0: every ball follows the plan; no re-grasp, no corrective moves."""
    regular = dataclasses.replace(SimConfig(), user=UserConfig(variability=0.0))
    cfgs = [RecordConfig(seed=3, trial=i + 1, sim=regular) for i in range(2)]
    record_sim_trials(cfgs, tmp_path, jobs=2)
    for p in sorted(tmp_path.glob("trial-*.mcap")):
        t = load(p)
        kinds = [e[2] for e in t.events]
        assert kinds.count("ball_transferred") == 5
        # no re-grasp (the user opening on a ball) and no slip; a rare drop in transport is
        # the task's physics, not the user's variety
        assert not [e for e in t.events if "left compartment" in e[4] or "slipped" in e[4]]
    # the same plan for every ball: the varied subject makes more cases per ball
    varied = dataclasses.replace(SimConfig(), user=UserConfig(variability=2.0))
    record_sim_trials(
        [RecordConfig(seed=3, trial=i + 1, sim=varied) for i in range(2)], tmp_path / "v", jobs=2
    )
    n_regular = sum(len(c.cases) for c in _cases(sorted(tmp_path.glob("trial-*.mcap"))))
    n_varied = sum(len(c.cases) for c in _cases(sorted((tmp_path / "v").glob("trial-*.mcap"))))
    assert n_varied > n_regular


def test_population_subjects_differ_and_are_seeded():
    a = subjects.population(4, seed=1)
    b = subjects.population(4, seed=1)
    c = subjects.population(4, seed=2)
    assert a == b
    assert a != c
    assert len({s.user.wrist_first_chance for s in a}) == 4
    assert len({s.seed for s in a}) == 4
    assert [s.name for s in a] == ["subject-01", "subject-02", "subject-03", "subject-04"]


def test_profile_files_are_checked_field_by_field(tmp_path):
    good = tmp_path / "slow.toml"
    good.write_text("switch_time_s = [1.2, 1.9, 2.5]\nwrist_first_chance = 0.5\n")
    s = subjects.profile(str(good))
    assert s.name == "slow"
    assert s.user.switch_time_s == (1.2, 1.9, 2.5)
    assert s.user.wrist_first_chance == 0.5
    assert s.user.max_speed == UserConfig().max_speed
    js = tmp_path / "j.json"
    js.write_text(json.dumps({"variability": 0}))
    assert subjects.profile(str(js)).user.variability == 0.0
    for text, match in (
        ("nonsense = 1\n", "unknown subject field"),
        ("switch_time_s = [1.0]\n", "takes 3 numbers"),
        ("wrist_first_chance = -1\n", "finite number"),
        ("wrist_first_chance = 'a'\n", "finite number"),
        ("= broken", "not a readable subject profile"),
    ):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=match):
            subjects.profile(str(bad))
    assert subjects.profile("varied").user.variability == 2.0
    assert subjects.profile("lab-id-17").user == UserConfig()


def test_record_a_population_through_the_cli(tmp_path):
    r = CliRunner().invoke(
        main,
        ["record", "--subjects", "2", "--trials", "1", "--seed", "4", "--duration", "5"]
        + ["--out", str(tmp_path)],
    )
    assert r.exit_code == 0, r.output
    files = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.mcap"))
    assert files == ["subject-01/trial-01.mcap", "subject-02/trial-01.mcap"]
    meta = [load(tmp_path / f).metadata for f in files]
    assert [m["dynswitch"]["subject"] for m in meta] == ["subject-01", "subject-02"]
    r = CliRunner().invoke(
        main, ["record", "--subject", str(tmp_path / "none.toml")] + ["--out", str(tmp_path / "x")]
    )
    assert r.exit_code == 1
    assert "no such subject profile file" in r.output


def test_every_subject_knob_is_documented_with_its_default():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "subjects.md").read_text()
    for f in dataclasses.fields(UserConfig):
        row = [line for line in doc.splitlines() if line.startswith(f"| `{f.name}` |")]
        assert row, f.name
        assert str(f.default) in row[0], (f.name, f.default)
