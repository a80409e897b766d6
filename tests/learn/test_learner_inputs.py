"""The learner's inputs: configuration JSON, state files and SPEC settings, checked where read.

Every malformed value is one line naming its key, whatever path it comes by (a --learner
file, a state file, a sweep SPEC); a tile coder or a state file that would take gigabytes
is refused before anything is allocated; a FIFO given as a learner input is refused, never
waited on.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynswitch.analysis.experiments import sweep as sw
from dynswitch.capture.config import RecordConfig
from dynswitch.capture.session import record_sim_trial
from dynswitch.cli import main
from dynswitch.learn import Horde, LearnerConfig, LearnError, TileCoderConfig
from dynswitch.schemas.errors import ConfigError

SMALL_TILES = TileCoderConfig(n_bins=2, n_tilings=2, arrays=((0, 1), (2, 3)))
TABLE_LIMIT = 1 << 30
"""The most bytes a learner's table may take (learn.tiles.MAX_TABLE_BYTES), as users read it."""


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("rec") / "trial-01.mcap"
    record_sim_trial(RecordConfig(seed=1, trial=1, duration_s=2.0), p)
    return p


def _one_line_error(result) -> str:
    """The CLI's one-line refusal: exit 1, ``Error: ...`` and nothing else, no traceback."""
    assert result.exit_code == 1, (result.exit_code, result.output, result.exception)
    assert not isinstance(result.exception, Exception) or isinstance(
        result.exception, SystemExit
    ), result.exception
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    return lines[0]


# -- 4. every value of a configuration checked where it is made, naming its key --------------

_NUMBERS_BAD = [True, False, None, "0.5", [0.5], {"a": 1}, float("nan"), float("inf"), 10**400]
_INTS_BAD = [True, False, None, "6", [6], 0.5, 6.0, float("nan"), float("inf")]

BAD_VALUES = {
    "gamma": [*_NUMBERS_BAD, -0.1, 1.0, 1.5, -(10**400)],
    "lambda_": [*_NUMBERS_BAD, -0.1, 1.0000001, 2],
    "alpha": [True, "0.1", [0.1], float("nan"), float("inf"), 0, -1.0, 10**400],
    "trace": [None, 1, True, ["replacing"], "Replacing", ""],
    "trace_decay": [None, 1, False, "gamma", {}],
    "algorithm": [None, 0, "sarsa", ["td_lambda"]],
    "n_gvfs": [*_INTS_BAD, 0, -1, 10**6, 10**400],
    "tiles.n_bins": [*_INTS_BAD, 0, -1, 12, 14, 10**400],
    "tiles.n_tilings": [*_INTS_BAD, 0, -3, 200, 10**400],
    "tiles.seed": [*_INTS_BAD, -1, 2**63, 10**400],
    "tiles.n_inputs": [*_INTS_BAD, 0, -1, 10**9],
    "tiles.bias": [0, 1, None, "true", [True]],
    "tiles.arrays": [
        None,
        5,
        "0,1",
        {"0": 1},
        [[0, True]],
        [[0, 0.5]],
        [[0, -1]],
        [[0, 32]],
        [[0, 1, 1]],
        [[]],
        [[0, [1]]],
        [7],
        [[0, 10**400]],
    ],
}


def _with(key: str, value: object) -> dict:
    d = LearnerConfig().to_dict()  # the paper's: 12 or 14 bins exceed its table bound
    if key.startswith("tiles."):
        d["tiles"][key.removeprefix("tiles.")] = value
    else:
        d[key] = value
    return d


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(sorted(BAD_VALUES)).flatmap(
        lambda key: st.tuples(st.just(key), st.sampled_from(BAD_VALUES[key]))
    ),
    st.booleans(),
)
def test_every_malformed_value_is_one_learn_error_naming_its_key(case, through_json):
    key, value = case
    d = _with(key, value)
    with pytest.raises(LearnError) as info:
        if through_json:
            LearnerConfig.from_json(json.dumps(d, allow_nan=True))
        else:
            LearnerConfig.from_dict(d)
    text = str(info.value)
    assert "\n" not in text and len(text) < 400
    assert key.rsplit(".", 1)[-1] in text, (key, value, text)


@settings(max_examples=200, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner),
        max_leaves=12,
    ),
    st.sampled_from([None, "tiles", "extra", "gamma", "tiles.arrays", "tiles.extra"]),
)
def test_any_json_value_anywhere_is_a_config_or_one_learn_error(value, key):
    d: object = value
    if key is not None:
        d = _with(key, value) if key != "extra" else {"extra": value}
        if key == "tiles":
            d = {"tiles": value}
    try:
        cfg = LearnerConfig.from_json(json.dumps(d, allow_nan=True))
    except LearnError as e:
        assert "\n" not in str(e)
    else:
        assert LearnerConfig.from_json(cfg.to_json()) == cfg


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"gamma": 0.9, "gamma": 0.95}', "'gamma' appears more than once"),
        ('{"gamma": NaN}', "gamma must be a finite number, got nan"),
        ('{"lambda_": Infinity}', "lambda_ must be a finite number, got inf"),
        ("[" * 100_000 + "]" * 100_000, "nests too deeply"),
        ('{"n_gvfs": ' + "9" * 5000 + "}", "not valid JSON"),
        ('{"tiles": {"seed": -1}}', "tiles.seed"),
        ('{"tiles": {"arrays": [[0, true], [2, 0.5]]}}', "tiles.arrays[0]"),
        ('{"tiles": {"bins": 6}}', "tiles.bins"),
    ],
)
def test_malformed_json_is_one_learn_error(text, message):
    with pytest.raises(LearnError) as info:
        LearnerConfig.from_json(text)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_columns_must_be_integers_not_bools_or_fractions():
    for arrays in (((0, True),), ((0, 0.5),), ((0, 1.0),)):
        with pytest.raises(LearnError, match=r"tiles\.arrays\[0\] must be an integer"):
            TileCoderConfig(arrays=arrays)


@pytest.mark.parametrize(
    "settings_line, key",
    [("'tiles.seed' = [-1]", "tiles.seed"), ("gamma = [1.0]", "gamma")],
)
def test_a_spec_setting_no_cell_could_run_is_refused_before_any_work(settings_line, key):
    text = f"[data]\nsimulate={{subjects=1}}\n[grid]\n{settings_line}\n"
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        sw.parse_spec(text)


def test_evaluate_with_gamma_1_is_one_line(tmp_path, recording):
    cfg = tmp_path / "learner.json"
    cfg.write_text('{"gamma": 1.0}')
    data = tmp_path / "data"
    data.mkdir()
    for i in (1, 2):
        (data / f"trial-0{i}.mcap").write_bytes(recording.read_bytes())
    r = CliRunner().invoke(
        main, ["evaluate", str(data), "--learner", str(cfg), "--out", str(tmp_path / "out")]
    )
    assert "gamma must be a number in [0, 1)" in _one_line_error(r)


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"tiles": {"seed": -1}}', "tiles.seed must be an integer in [0,"),
        ('{"tiles": {"arrays": [[0, true]]}}', "tiles.arrays[0] must be an integer, got True"),
        ("[" * 50_000 + "]" * 50_000, "nests too deeply"),
        ('{"gamma": 1}', "gamma must be a number in [0, 1), got 1"),
    ],
)
def test_learner_json_through_the_cli_is_one_line_naming_the_key(
    tmp_path, recording, text, message
):
    cfg = tmp_path / "learner.json"
    cfg.write_text(text)
    r = CliRunner().invoke(
        main, ["replay", str(recording), "--learner", str(cfg), "--out", str(tmp_path / "p.mcap")]
    )
    line = _one_line_error(r)
    assert message in line and str(cfg) in line


# -- 3. the tile coder's table is bounded when it is configured ------------------------------


def test_the_papers_table_passes_with_a_wide_margin():
    cfg = LearnerConfig()
    assert cfg.tiles.n_features == 1_306_369
    table = cfg.tiles.n_features * (2 * cfg.n_gvfs + 4) * 8
    assert table * 8 < TABLE_LIMIT
    assert TileCoderConfig(n_bins=9).n_features > 5 * cfg.tiles.n_features  # 9 bins pass


@pytest.mark.parametrize("n_bins", [12, 14])
def test_a_coder_whose_table_takes_gigabytes_is_refused_when_configured(n_bins):
    with pytest.raises(LearnError) as info:
        TileCoderConfig(n_bins=n_bins)
    text = str(info.value)
    assert f"n_bins {n_bins}" in text and f"{TABLE_LIMIT:,} bytes" in text
    # with many GVFs a coder that alone fits is refused for the learner's whole table
    with pytest.raises(LearnError, match=r"1,306,369 features x 1000 GVFs would take"):
        LearnerConfig(n_gvfs=1000)


MEMORY_SCRIPT = """
import resource, sys
from dynswitch.cli import main
usage = int(open("/proc/self/statm").read().split()[0]) * resource.getpagesize()
limit = usage + (int(sys.argv[1]) << 20)
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
sys.argv = ["dynswitch", *sys.argv[2:]]
main()
"""


def _cli_within(
    memory_mb: int, args: list[str], timeout: float = 120
) -> subprocess.CompletedProcess:
    """The CLI run in a process of its own that may take only ``memory_mb`` more address
    space than it holds once imported (a refusal must come before any large allocation)."""
    return subprocess.run(
        [sys.executable, "-c", MEMORY_SCRIPT, str(memory_mb), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _refused(r: subprocess.CompletedProcess) -> str:
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith("Error: "), r.stderr[-3000:]
    return lines[0]


def test_a_12_bin_coder_in_learner_json_is_refused_without_taking_the_memory(tmp_path, recording):
    cfg = tmp_path / "learner.json"
    cfg.write_text('{"tiles": {"n_bins": 12}}')
    r = _cli_within(
        600, ["replay", str(recording), "--learner", str(cfg), "--out", str(tmp_path / "p.mcap")]
    )
    assert "n_bins 12" in _refused(r)


def _small_state(tmp_path, tiles: TileCoderConfig = SMALL_TILES) -> Path:
    horde = Horde(LearnerConfig(tiles=tiles))
    rng = np.random.default_rng(0)
    horde.run(rng.uniform(size=(50, 32)), rng.uniform(size=(50, 4)))
    path = tmp_path / "small.npz"
    horde.save(path)
    return path


def _rewritten(src: Path, dst: Path, replace: dict[str, object]) -> Path:
    """``src``'s members, with those named in ``replace`` swapped for the given bytes (or
    callables writing into an open member), deflated."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        names = [n for n in zin.namelist() if n not in replace]
        for name in names:
            zout.writestr(name, zin.read(name))
        for name, content in replace.items():
            if callable(content):
                with zout.open(name, "w", force_zip64=True) as m:
                    content(m)
            else:
                zout.writestr(name, content)
    return dst


def _npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    header = f"{{'descr': '{dtype}', 'fortran_order': False, 'shape': {shape}, }}"
    header = header.ljust(118) + "\n"
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode()


def test_a_state_file_whose_arrays_inflate_gigabytes_is_refused_before_decompressing(
    tmp_path, recording
):
    m = 1 << 25  # closed epochs: hist_z 1 GiB, hist_d 256 MiB of zeros, deflated to 1.3 MB

    def zeros(shape):
        def write(f):
            f.write(_npy_header(shape))
            block = bytes(1 << 24)
            left = int(np.prod(shape)) * 8
            while left:
                f.write(block[: min(left, len(block))])
                left -= min(left, len(block))

        return write

    bomb = _rewritten(
        _small_state(tmp_path),
        tmp_path / "bomb.npz",
        {"hist_z.npy": zeros((m, 4)), "hist_d.npy": zeros((m,))},
    )
    assert bomb.stat().st_size < 8 << 20
    r = _cli_within(
        600,
        ["replay", str(recording), "--learner-state", str(bomb), "--out", str(tmp_path / "p.mcap")],
    )
    line = _refused(r)
    assert str(bomb) in line and "refused: its arrays would expand to" in line


def test_a_state_file_holding_a_12_bin_coder_is_refused_without_taking_the_memory(
    tmp_path, recording
):
    # the paper's layout with 2 bins: the same arrays as 12 bins would have, but the table
    src = _small_state(tmp_path, TileCoderConfig(n_bins=2))
    with np.load(src) as npz:
        arrays = {k: npz[k] for k in npz.files}
    big = LearnerConfig(tiles=TileCoderConfig(n_bins=2)).to_dict()
    big["tiles"]["n_bins"] = 12
    arrays["config_json"] = np.array(json.dumps(big))
    bad = tmp_path / "big.npz"
    np.savez(bad, **arrays)
    r = _cli_within(
        600,
        ["replay", str(recording), "--learner-state", str(bad), "--out", str(tmp_path / "p.mcap")],
    )
    line = _refused(r)
    assert "invalid configuration" in line and "n_bins 12" in line


@pytest.mark.parametrize(
    "member, content, message",
    [
        ("notes.txt", b"hello", "unexpected member 'notes.txt'"),
        ("p.npy", b"\x93NUMPY\x02\x00" + (70_000).to_bytes(4, "little") + b" " * 70_000, "p.npy"),
        ("p.npy", b"not an array", "is not an .npy array"),
        ("rows.npy", _npy_header((10**6, 12)) + bytes(64), "declares"),
    ],
)
def test_a_state_member_that_is_not_one_of_its_arrays_is_one_line(
    tmp_path, recording, member, content, message
):
    bad = _rewritten(_small_state(tmp_path), tmp_path / "bad.npz", {member: content})
    r = CliRunner().invoke(
        main,
        ["replay", str(recording), "--learner-state", str(bad), "--out", str(tmp_path / "p.mcap")],
    )
    line = _one_line_error(r)
    assert message in line and str(bad) in line


# -- 5. a FIFO given as a learner input is refused, never waited on --------------------------


def _fifo(tmp_path) -> Path:
    p = tmp_path / "fifo"
    os.mkfifo(p)
    return p


def _cli(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dynswitch.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,  # a reader waiting on the FIFO would wait for ever; this ends the test
    )


@pytest.mark.parametrize("option", ["--learner", "--learner-state"])
def test_replay_refuses_a_fifo_as_a_learner_input(tmp_path, recording, option):
    fifo = _fifo(tmp_path)
    r = _cli(["replay", str(recording), option, str(fifo), "--out", str(tmp_path / "p.mcap")])
    line = _refused(r)
    assert str(fifo) in line and "is a FIFO" in line


def test_record_refuses_a_fifo_as_the_learner_state(tmp_path):
    fifo = _fifo(tmp_path)
    r = _cli(
        [
            "record",
            "--rig",
            "sim",
            "--duration",
            "1",
            "--learner-state",
            str(fifo),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    line = _refused(r)
    assert str(fifo) in line and "is a FIFO" in line
