"""Subject profiles, sweep SPECs and simulated populations: every value checked where it is
read, every size bounded before anything is built, every input opened safely.

A bad value is one line naming the file and the key, with exit 1 and no traceback, before
any trial is recorded; a trial that fails part-way is never left looking whole; a FIFO or a
device among the inputs is refused at once instead of blocking."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynswitch.analysis.experiments import sweep as sw
from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trial
from dynswitch.capture.sim import subjects
from dynswitch.capture.sim.user import CHOICES, LIMITS, RANGES, UserConfig
from dynswitch.cli import EXIT_DAMAGED, main
from dynswitch.schemas.errors import ConfigError

FIELDS = {f.name: f for f in dataclasses.fields(UserConfig)}
TUPLES = {k for k, v in dataclasses.asdict(UserConfig()).items() if isinstance(v, tuple)}


def _one_line_error(output: str) -> str:
    """The single ``Error: ...`` line of a refused command (asserting there is just one)."""
    assert "Traceback" not in output, output
    lines = [ln for ln in output.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("Error: ")]
    assert len(errors) == 1, output
    return errors[0]


def _cli(*args: str, timeout: float = 240, memory_gb: int = 3) -> subprocess.CompletedProcess:
    """``python -m dynswitch.cli ARGS`` in a subprocess whose address space is capped at
    ``memory_gb`` (a command that tries to take all memory fails instead of the machine),
    killed after a generous ``timeout`` (a blocked read fails the test instead of hanging)."""

    def cap() -> None:
        limit = memory_gb << 30
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    return subprocess.run(
        [sys.executable, "-m", "dynswitch.cli", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=cap,
    )


# --- subject profiles -------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, key",
    [
        ("variability = 1e308\n", "variability"),
        ("speed_sigma = 1e308\n", "speed_sigma"),
        ("hesitation_s = [2.0, 1.0]\n", "hesitation_s"),
        ("give_up_s = 123456789012345678901234567890\n", "give_up_s"),
        ("slip_chance = 1.5\n", "slip_chance"),
        ("weak_press_chance = 2\n", "weak_press_chance"),
        ("order_blind = 5\n", "order_blind"),
        ("switch_time_jitter = nan\n", "switch_time_jitter"),
        ("max_speed = [1.0, 2.0, inf, 4.0]\n", "max_speed"),
        ("press_activation = true\n", "press_activation"),
    ],
)
def test_a_bad_profile_value_is_refused_before_any_trial(tmp_path, text, key):
    """`record --subject PROFILE`: one line naming the file and the key, exit 1, no trial."""
    prof = tmp_path / "bad.toml"
    prof.write_text(text)
    out = tmp_path / "out"
    args = ["record", "--rig", "sim", "--subject", str(prof), "--duration", "2"]
    r = CliRunner().invoke(main, [*args, "--out", str(out)])
    assert r.exit_code == 1, r.output
    line = _one_line_error(r.output)
    assert str(prof) in line and key in line
    assert not list(out.glob("*.mcap")) if out.exists() else True


@pytest.mark.parametrize(
    "text, key",
    [
        ('{"slip_chance": NaN}', "slip_chance"),
        ('{"variability": 1e400}', "variability"),
        ('{"order_blind": 0, "order_blind": 3}', "order_blind"),
    ],
)
def test_a_bad_json_profile_is_refused_naming_the_key(tmp_path, text, key):
    prof = tmp_path / "bad.json"
    prof.write_text(text)
    r = CliRunner().invoke(main, ["record", "--subject", str(prof), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1, r.output
    line = _one_line_error(r.output)
    assert str(prof) in line and key in line


def test_every_knob_has_limits_and_its_default_lies_within_them():
    assert set(LIMITS) == set(FIELDS)
    for key, value in dataclasses.asdict(UserConfig()).items():
        for v in value if isinstance(value, tuple) else (value,):
            assert LIMITS[key].lo <= v <= LIMITS[key].hi, key
    for s in subjects.population(40, seed=3):  # a drawn population stays within them too
        subjects.user_config(dataclasses.asdict(s.user), "population")


def _bad_scalar(key: str) -> st.SearchStrategy[Any]:
    """Values knob ``key`` must refuse: out of range, not finite, huge, not a number."""
    lim = LIMITS[key]
    out_of_range = st.floats(allow_nan=False).filter(lambda v: not lim.lo <= v <= lim.hi)
    bad = [
        out_of_range,
        st.integers().filter(lambda v: not lim.lo <= v <= lim.hi),
        st.just(math.nan),
        st.sampled_from([math.inf, -math.inf, 10**30, -(10**30), True, False]),
        st.text(max_size=5),
        st.none(),
        st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    ]
    if key in CHOICES:
        bad.append(
            st.floats(lim.lo, lim.hi).filter(lambda v: v not in CHOICES[key])  # between
        )
    return st.one_of(bad)


@st.composite
def _malformed(draw: st.DrawFn) -> tuple[str, Any]:
    """One knob of a profile and a value it must refuse."""
    key = draw(st.sampled_from(sorted(FIELDS)))
    if key not in TUPLES:
        return key, draw(_bad_scalar(key))
    n = len(getattr(UserConfig(), key))
    lim = LIMITS[key]
    good = st.floats(lim.lo, lim.hi)
    kind = draw(st.sampled_from(["length", "element", "reversed", "scalar"]))
    if kind == "length":
        size = draw(st.integers(0, 6).filter(lambda k: k != n))
        return key, draw(st.lists(good, min_size=size, max_size=size))
    if kind == "element" or (kind == "reversed" and key not in RANGES):
        values = draw(st.lists(good, min_size=n, max_size=n))
        values[draw(st.integers(0, n - 1))] = draw(_bad_scalar(key))
        return key, values
    if kind == "reversed":
        lo, hi = sorted(draw(st.lists(good, min_size=2, max_size=2, unique=True)))
        return key, [hi, lo]
    return key, draw(st.one_of(st.floats(lim.lo, lim.hi), st.text(max_size=4)))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_malformed())
def test_any_malformed_profile_value_is_one_config_error_naming_the_key(bad):
    """The class: any knob, any bad value gives one ConfigError naming the file and the key,
    and no other exception."""
    key, value = bad
    with pytest.raises(ConfigError) as e:
        subjects.user_config({key: value}, "p.toml")
    message = str(e.value)
    assert message.startswith("p.toml: ") and key in message and "\n" not in message
    assert len(message) < 200


def _extreme_profile(end: str) -> dict[str, Any]:
    """Every knob at the end ``end`` ("lo" or "hi") of its limits."""
    out: dict[str, Any] = {}
    for key, default in dataclasses.asdict(UserConfig()).items():
        v = getattr(LIMITS[key], end)
        out[key] = [v] * len(default) if isinstance(default, tuple) else v
    return out


@pytest.mark.parametrize("end", ["lo", "hi"])
def test_a_subject_at_the_ends_of_every_limit_records_a_whole_trial(tmp_path, end):
    """Whatever a profile may hold, a trial runs: no overflow, nothing past the trial's end."""
    user = subjects.user_config(_extreme_profile(end), "extreme")
    cfg = RecordConfig(duration_s=4.0)
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, user=user))
    result = record_sim_trial(cfg, tmp_path / "trial-01.mcap", stop=None)
    assert result.steps == 200
    r = CliRunner().invoke(main, ["info", str(tmp_path / "trial-01.mcap")])
    assert r.exit_code == 0 and "DAMAGED" not in r.output, r.output


def test_a_trial_that_fails_part_way_is_left_damaged_not_whole(tmp_path):
    """The second class: when the simulation raises mid-trial the file keeps no summary, so
    `info` calls it damaged (exit 2), never a short trial that looks whole."""
    path = tmp_path / "trial-01.mcap"

    def fail_at_one_second(step: int) -> None:
        if step == 50:
            raise RuntimeError("the simulation failed")

    with pytest.raises(RuntimeError):
        record_sim_trial(RecordConfig(duration_s=4.0), path, on_step=fail_at_one_second, stop=None)
    r = CliRunner().invoke(main, ["info", str(path)])
    assert r.exit_code == EXIT_DAMAGED, r.output
    assert "DAMAGED" in r.output


def test_a_population_too_large_is_refused_at_once():
    """population() itself refuses before drawing (10^9 subjects once took all memory)."""
    code = (
        "from dynswitch.capture.sim import subjects\n"
        "from dynswitch.schemas.errors import ConfigError\n"
        "try:\n    subjects.population(10**9, 1)\n"
        "except ConfigError as e:\n    print(e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "1 to 999 subjects" in r.stdout, r.stdout + r.stderr
    for n in (0, 1000, True, 2.0):
        with pytest.raises(ConfigError):
            subjects.population(n, 1)  # type: ignore[arg-type]


@pytest.mark.parametrize("command", [["record", "--rig", "sim"], ["study"]])
def test_subjects_on_the_command_line_are_bounded(tmp_path, command):
    r = CliRunner().invoke(main, [*command, "--subjects", "1000000000", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "1<=x<=999" in r.output, r.output
    assert not list(tmp_path.rglob("*.mcap"))


# --- sweep SPECs ------------------------------------------------------------------------

SIM = "[data]\nsimulate = { subjects = 1, trials = 3, seed = 1, duration = 5 }\n"
GRID = "[grid]\nlambda_ = [0.9, 0.99]\n"


@pytest.mark.parametrize(
    "text, named",
    [
        # [data]
        ("[data]\nsimulate = { subjects = 1.5 }\n" + GRID, "[data] simulate.subjects"),
        ("[data]\nsimulate = { subjects = true }\n" + GRID, "[data] simulate.subjects"),
        ("[data]\nsimulate = { trials = 1000 }\n" + GRID, "[data] simulate.trials"),
        ("[data]\nsimulate = { duration = nan }\n" + GRID, "[data] simulate.duration"),
        ("[data]\nsimulate = { duration = inf }\n" + GRID, "[data] simulate.duration"),
        ("[data]\nrecordings = 5\n" + GRID, "[data] recordings"),
        ("[data]\nrecordings = 'x'\nother = 1\n" + GRID, "[data]"),
        ("data = 5\n" + GRID, "[data]"),
        # [base]
        (SIM + "[base]\ngamma = 1.5\n" + GRID, "[base] gamma"),
        (SIM + "[base]\ngamma = 0.9\n[grid]\ngamma = [0.9, 0.99]\n", "[grid] gamma"),
        ("base = [1]\n" + SIM + GRID, "[base]"),
        # [grid]
        (SIM + "[grid]\ngamma = [0.9, nan]\n", "[grid] gamma"),
        (SIM + "[grid]\ngamma = [0.9, 0.9]\n", "[grid] gamma"),
        (SIM + "[grid]\nsignals = ['all', 'all']\n", "[grid] signals"),
        (SIM + "[grid]\ntiles.n_bins = [4, true]\n", "[grid] tiles.n_bins"),
        (SIM + "[grid]\ntiles.n_bins = [4, 4.5]\n", "[grid] tiles.n_bins"),
        (SIM + "[grid]\ntrace = [[[['replacing']]]]\n", "[grid] trace"),
        (SIM + "[grid]\ngamma = 0.9\n", "[grid] gamma"),
        (SIM + "[grid]\ngamma = []\n", "[grid] gamma"),
        ("grid = 'all'\n" + SIM, "[grid]"),
        (SIM + "[grid]\nlambda_ = " + "[" * 600 + "]" * 600 + "\n", "nested too deeply"),
        # [random]
        (SIM + "[random]\nsamples = 1e3\n", "[random] samples"),
        (SIM + "[random]\nsamples = 2\nseed = -1\n", "[random] seed"),
        (SIM + "[random]\nsamples = 2\nalpha = { uniform = [0, inf] }\n", "[random] alpha"),
        (SIM + "[random]\nsamples = 2\nalpha = { uniform = [nan, 1] }\n", "[random] alpha"),
        (SIM + "[random]\nsamples = 2\ngamma = { uniform = [0.5, 2] }\n", "[random] gamma"),
        (SIM + "[random]\nsamples = 2\nalpha = { uniform = [-1e308, 1e308] }\n", "alpha"),
        (SIM + "[random]\nsamples = 2\ntrace = ['nope']\n", "[random] trace"),
        # [cv]
        (SIM + GRID + "[cv]\nfolds = true\n", "[cv] folds"),
        (SIM + GRID + "[cv]\nfolds = 2.0\n", "[cv] folds"),
        (SIM + GRID + "[cv]\npasses = 100000000000000000000\n", "[cv] passes"),
        (SIM + GRID + "[cv]\nfrozen_test = 1\n", "[cv] frozen_test"),
        ("cv = 3\n" + SIM + GRID, "[cv]"),
        (SIM + GRID + "[cv]\nfolds = 2\nfold = 3\n", "[cv]"),
    ],
)
def test_a_bad_spec_value_is_one_line_naming_the_key(tmp_path, text, named):
    """`sweep SPEC --out OUT --local`: exit 1, one line naming the SPEC file and the
    [table] key, no traceback, nothing simulated or written."""
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(out), "--local"])
    assert r.exit_code == 1, r.output
    line = _one_line_error(r.output)
    assert line.startswith(f"Error: {spec}: ") and named in line, line
    assert len(line) < 300
    assert not out.exists()


def _spec_doc(table: str, key: str, value: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "data": {"simulate": {"subjects": 1, "trials": 3}},
        "grid": {"lambda_": [0.9]},
        "cv": {"folds": 2},
    }
    if table == "simulate":
        doc["data"]["simulate"][key] = value
    else:
        doc.setdefault(table, {})[key] = value
    return doc


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # TOML's escapes are not JSON's surrogates
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def _toml(doc: dict[str, Any]) -> str:
    lines = []
    for table, body in doc.items():
        lines.append(f"[{table}]")
        for k, v in body.items():
            if isinstance(v, dict):
                inner = ", ".join(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
                lines.append(f"{k} = {{ {inner} }}")
            else:
                lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


INT_SLOTS = {
    ("simulate", "subjects"): (1, 999),
    ("simulate", "trials"): (2, 999),
    ("simulate", "seed"): (0, 2**32 - 1),
    ("cv", "folds"): (2, 1000),
    ("cv", "passes"): (1, 1000),
}
BAD_INTS = st.one_of(
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(alphabet="ab1 .", max_size=3),
    st.lists(st.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(INT_SLOTS)), BAD_INTS)
def test_any_bad_count_in_a_spec_is_one_config_error_naming_it(slot, value):
    """The class for the SPEC's counts and seeds: anything but an integer in range is one
    ConfigError naming the key, and no other exception."""
    lo, hi = INT_SLOTS[slot]
    good = isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi
    table, key = slot
    text = _toml(_spec_doc(table, key, value))
    if good:
        sw.parse_spec(text)
        return
    with pytest.raises(ConfigError) as e:
        sw.parse_spec(text, "s.toml")
    assert str(e.value).startswith("s.toml: ") and key in str(e.value)
    assert "\n" not in str(e.value)


SIXTEEN = ", ".join(str(k) for k in range(1, 17))
FRACTIONS = ", ".join(f"{k / 20}" for k in range(1, 17))
HUGE_GRID = "".join(
    f"{k} = [{SIXTEEN}]\n" for k in ("tiles.n_bins", "tiles.n_tilings", "tiles.seed")
) + "".join(f"{k} = [{FRACTIONS}]\n" for k in ("lambda_", "gamma", "alpha"))


@pytest.mark.parametrize(
    "text, named",
    [
        (SIM + "[grid]\n" + HUGE_GRID, "16,777,216 configurations (16 x 16 x 16 x 16 x 16 x 16)"),
        (SIM + "[random]\nsamples = 1000000000000\n", "[random] samples"),
        ("[data]\nsimulate = { seed = 123456789012345678901234567890 }\n" + GRID, "simulate.seed"),
        ("[data]\nsimulate = { subjects = 999, trials = 999 }\n" + GRID, "[data] simulate"),
        ("[data]\nsimulate = { subjects = 1000000000, trials = 999 }\n" + GRID, "subjects"),
        (
            "[data]\nsimulate = { subjects = 999, trials = 10 }\n[grid]\n"
            f"lambda_ = [{', '.join(str(k / 1000) for k in range(1, 201))}]\n",
            "cells",
        ),
    ],
)
def test_a_sweep_too_large_is_refused_at_once_without_taking_memory(tmp_path, text, named):
    """16 million configurations, 10^12 samples, 10^9 subjects, 200,000 cells: refused in
    one line under a 3 GB address-space cap (they once ended in MemoryError after 22-75 s,
    or took all memory)."""
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    r = _cli("sweep", str(spec), "--out", str(tmp_path / "out"), "--local", timeout=240)
    assert r.returncode == 1, r.stderr[-2000:]
    line = _one_line_error(r.stderr)
    assert named in line, line
    assert not (tmp_path / "out" / "data").exists()


def test_recordings_of_more_cells_than_a_sweep_holds_are_refused(tmp_path):
    """With recordings the number of subjects is known only from the directory: checked
    there, before the plan is built (and before anything is read)."""
    for k in range(3):
        d = tmp_path / "rec" / f"s{k}"
        d.mkdir(parents=True)
        for t in range(2):
            (d / f"trial-{t:02d}.mcap").write_bytes(b"not read")
    lam = ", ".join(f"{k / 100000:.5f}" for k in range(1, 40001))
    spec = tmp_path / "spec.toml"
    spec.write_text(f"[data]\nrecordings = 'rec'\n[grid]\nlambda_ = [{lam}]\n[cv]\nfolds = 2\n")
    r = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(tmp_path / "out"), "--local"])
    assert r.exit_code == 1, r.output
    line = _one_line_error(r.output)
    assert "40,000 configurations x 3 subjects" in line and "100,000 cells" in line


# --- inputs that are not regular files ---------------------------------------------------


def _recordings_with(tmp_path: Path, make) -> tuple[Path, Path]:
    """A SPEC over DIR/subject/ holding two regular files and ``make(path)`` (the third)."""
    d = tmp_path / "rec" / "subject-01"
    d.mkdir(parents=True)
    for t in (1, 2):
        (d / f"trial-{t:02d}.mcap").write_bytes(b"a recording's bytes")
    odd = d / "trial-03.mcap"
    make(odd)
    spec = tmp_path / "spec.toml"
    spec.write_text("[data]\nrecordings = 'rec'\n[grid]\nlambda_ = [0.9]\n[cv]\nfolds = 2\n")
    return spec, odd


@pytest.mark.parametrize(
    "make, kind",
    [(os.mkfifo, "a FIFO"), (lambda p: p.symlink_to("/dev/zero"), "a character device")],
)
def test_a_fifo_or_dev_zero_among_the_recordings_is_refused_not_hashed(tmp_path, make, kind):
    """Hashing a FIFO blocked (deaf to Ctrl-C) and /dev/zero streamed for ever: refused at
    once, naming the file. Bounded by the subprocess's timeout, not by a timing assert."""
    spec, odd = _recordings_with(tmp_path, make)
    r = _cli("sweep", str(spec), "--out", str(tmp_path / "out"), "--local", timeout=240)
    assert r.returncode == 1, r.stderr[-2000:]
    line = _one_line_error(r.stderr)
    assert str(odd) in line and kind in line, line


@pytest.mark.parametrize("what", ["spec", "profile"])
def test_a_fifo_as_spec_or_profile_is_refused_as_a_fifo(tmp_path, what):
    fifo = tmp_path / ("spec.toml" if what == "spec" else "fifo.toml")
    os.mkfifo(fifo)
    if what == "spec":
        args = ["sweep", str(fifo), "--out", str(tmp_path / "out"), "--local"]
    else:
        args = ["record", "--rig", "sim", "--subject", str(fifo), "--out", str(tmp_path / "o")]
    r = _cli(*args, timeout=240)
    assert r.returncode == 1, r.stderr[-2000:]
    line = _one_line_error(r.stderr)
    assert str(fifo) in line and "is a FIFO" in line, line
