"""``dynswitch sweep``: which learner settings, which signals, for which subjects.

A SPEC (TOML) names the data, a grid or a random search over learner settings, and the
cross-validation. Every *cell* (one configuration on one subject's recordings) is
cross-validated as ``evaluate`` does (:func:`analysis.evaluate.cross_validate`: the same
folds, passes, learned and frozen rows, fixed orders and context-only baselines); each fold
gives one row of the table ``OUT/results.parquet``.

SPEC::

    [data]
    simulate = { subjects = 3, trials = 4, seed = 1, duration = 30 }  # or: recordings = "DIR"
    [base]               # settings held fixed (optional)
    trace = "replacing"
    [grid]               # every combination; or [random] with samples, seed and ranges
    lambda_ = [0.9, 0.99, 0.999]
    gamma = [0.98, 0.992]
    tiles.n_bins = [4, 6]
    signals = ["all", ["extensor_mav", "flexor_mav"]]
    [cv]
    folds = 4
    passes = 2

Settings: any field of :class:`learn.LearnerConfig` but ``n_gvfs`` and ``tiles``
(``gamma``, ``lambda_``, ``alpha``, ``trace``, ``trace_decay``, ``algorithm``), the tile
coder's layout (``tiles.n_bins``, ``tiles.n_tilings``, ``tiles.bias``, ``tiles.seed``) and
``signals``: the fifth axis of the paper's arrays, ``"all"`` (its 28 signals) or a list of
signal names or columns (4 to 31), one five-axis array each. ``[random]`` draws ``samples``
configurations with ``seed``: a list is a choice, ``{ uniform = [lo, hi] }`` and
``{ log_uniform = [lo, hi] }`` ranges (drawn values kept to 6 significant digits).

Simulated subjects are the population of ``record --subjects`` (OUT/data/subject-NN/);
recordings are DIR/<subject>/*.mcap, or DIR/*.mcap for one subject.

Resumable: each finished cell is written at once to OUT/cells/<key>.parquet (the key hashes
the cell's recordings, configuration and cross-validation), and a rerun skips the cells it
finds; results.parquet is rebuilt from whole cells only, so an interrupted sweep leaves a
consistent table.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import itertools
import json
import logging
import math
import os
import shutil
import tomllib
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...inputs import TEXT_LIMIT, check_regular, open_regular, read_text
from ...learn import LearnerConfig, LearnError, TileCoderConfig
from ...outputs import (
    check_inner_dir,
    check_output,
    inner_dir,
    output_dir,
    own,
    owned,
    remove_owned,
    write_atomic,
)
from ...schemas.catalogue import N_POSITION_AXES, SIGNAL_NAMES
from ...schemas.errors import ConfigError, DynswitchError, ReadError, RecordingError
from .. import baselines as bl
from .. import confidence as ci
from .. import switching as sw
from ..crossval import EvalConfig, FoldResult, cross_validate, prepare
from ..engine import Engine, Shared, resolve

log = logging.getLogger(__name__)

LEARNER_KEYS = ("gamma", "lambda_", "alpha", "trace", "trace_decay", "algorithm")
TILE_KEYS = ("tiles.n_bins", "tiles.n_tilings", "tiles.bias", "tiles.seed")
SETTINGS = (*LEARNER_KEYS, *TILE_KEYS, "signals")
"""Every setting a SPEC may name; each is a column of the table."""
FIFTH_AXIS = tuple(range(N_POSITION_AXES, len(SIGNAL_NAMES)))
ROWS = ("learned", "learned_frozen", "expert", "best_fixed", *bl.BASELINES)
"""The orders every fold is scored under, as in ``evaluate``'s report."""
METRICS = ("switching_cases", "first_rank_pct", "expected_transition_s")
TABLE = "results.parquet"
SPEC_COPY = "sweep.json"
CELLS = "cells"
SUMMARY = "summary.md"


@dataclass(frozen=True)
class DataSpec:
    simulate: dict[str, Any] | None = None  # subjects, trials, seed, duration
    recordings: str | None = None


@dataclass(frozen=True)
class Spec:
    data: DataSpec
    configs: tuple[dict[str, Any], ...]  # the settings of each configuration, in order
    swept: tuple[str, ...]  # the settings that vary
    cv: EvalConfig

    def to_dict(self) -> dict[str, Any]:
        return {
            "data": dataclasses.asdict(self.data),
            "configs": [dict(c) for c in self.configs],
            "swept": list(self.swept),
            "cv": _cv_dict(self.cv),
        }


def _cv_dict(cv: EvalConfig) -> dict[str, Any]:
    return {
        "folds": cv.folds,
        "passes": cv.passes,
        "test_learning": cv.test_learning,
        "merge_steps": cv.merge_steps,
        "switch_cost_s": list(cv.switch_cost_s),
    }


# --- the SPEC -------------------------------------------------------------------------------


def _flatten(table: Any, where: str) -> dict[str, Any]:
    """``tiles = { n_bins = [...] }`` and ``tiles.n_bins = [...]`` alike to "tiles.n_bins".

    ``table`` is the SPEC's table ``[where]``; anything but a table of known settings is one
    :class:`ConfigError` naming the table and the setting."""
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}]: a table of settings, not {_show(table)}")
    out: dict[str, Any] = {}
    for k, v in table.items():
        if k == "tiles" and isinstance(v, dict):
            for kk, vv in v.items():
                out[f"tiles.{kk}"] = vv
        else:
            out[k] = v
    unknown = sorted(set(out) - set(SETTINGS))
    if unknown:
        raise ConfigError(
            f"[{where}]: unknown setting {_show(unknown[0])} (one of {', '.join(SETTINGS)})"
        )
    return out


def _show(v: Any, most: int = 40) -> str:
    """``repr(v)`` on one line, cut to ``most`` characters, for a refusal."""
    try:
        text = " ".join(repr(v).split())
    except (ValueError, RecursionError):  # an integer too long to print, a deep list
        return "a value too large to show"
    return text if len(text) <= most else text[: most - 3] + "..."


def signals_name(value: Any) -> str:
    """The table's text for a signal subset: "all" or the names joined by commas."""
    cols = signal_columns(value)
    return "all" if cols == FIFTH_AXIS else ",".join(SIGNAL_NAMES[c] for c in cols)


def signal_columns(value: Any) -> tuple[int, ...]:
    """The fifth-axis columns of a subset: "all", or a list of names or columns 4-31."""
    if value == "all":
        return FIFTH_AXIS
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, list | tuple) or not value:
        raise ConfigError(f"signals: {value!r} is not 'all' or a list of signals")
    cols = []
    for v in value:
        if isinstance(v, str) and v in SIGNAL_NAMES:
            c = SIGNAL_NAMES.index(v)
        elif isinstance(v, int) and not isinstance(v, bool):
            c = v
        else:
            raise ConfigError(f"signals: {v!r} is not a signal name or column")
        if c not in FIFTH_AXIS:
            raise ConfigError(
                f"signals: {v!r} is not a fifth-axis signal (columns {FIFTH_AXIS[0]}-"
                f"{FIFTH_AXIS[-1]}; the positions are on every array)"
            )
        cols.append(c)
    if len(set(cols)) != len(cols):
        raise ConfigError(f"signals: {value!r} names a signal twice")
    return tuple(sorted(cols))


def learner_config(settings: dict[str, Any]) -> LearnerConfig:
    """The learner configuration of one cell's settings (the paper's for the others)."""
    tiles = {k.removeprefix("tiles."): v for k, v in settings.items() if k.startswith("tiles.")}
    if "signals" in settings:
        cols = signal_columns(settings["signals"])
        tiles["arrays"] = [[*range(N_POSITION_AXES), c] for c in cols]
    try:
        coder = _coder(json.dumps(tiles, sort_keys=True))
        learner = {k: v for k, v in settings.items() if k in LEARNER_KEYS}
        return LearnerConfig(**learner, tiles=coder)
    except (LearnError, TypeError, ValueError, ArithmeticError) as e:
        raise ConfigError(f"configuration {settings}: {e}") from None


@functools.lru_cache(maxsize=64)
def _coder(tiles_json: str) -> TileCoderConfig:
    """The tile coder of the paper with the tile settings ``tiles_json`` (JSON) changed;
    cached, since a SPEC's configurations share a few coders and building one is most of the
    cost of checking a configuration (a grid of 100,000 is checked in seconds)."""
    return TileCoderConfig.from_dict({**TileCoderConfig().to_dict(), **json.loads(tiles_json)})


def _canonical(key: str, value: Any) -> Any:
    if key == "signals":
        return signals_name(value)
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key}: {value} is not a finite number")
    return value


def _finite(b: Any) -> bool:
    """Whether ``b`` is a real number (not a bool) that is finite."""
    return isinstance(b, int | float) and not isinstance(b, bool) and math.isfinite(b)


def _draw(key: str, how: Any, rng: np.random.Generator) -> Any:
    """One value of setting ``key`` of ``[random]``: a choice of list ``how``, or a draw from
    ``{ uniform = [lo, hi] }`` / ``{ log_uniform = [lo, hi] }`` (6 significant digits)."""
    if isinstance(how, list):
        if not how:
            raise ConfigError(f"[random] {key}: an empty list")
        return how[int(rng.integers(len(how)))]
    if isinstance(how, dict) and len(how) == 1:
        ((kind, bounds),) = how.items()
        if (
            kind in ("uniform", "log_uniform")
            and isinstance(bounds, list)
            and len(bounds) == 2
            and all(_finite(b) for b in bounds)
            and bounds[0] < bounds[1]
            and math.isfinite(float(bounds[1]) - float(bounds[0]))
            and (kind == "uniform" or bounds[0] > 0)
        ):
            lo, hi = (float(b) for b in bounds)
            v = (
                rng.uniform(lo, hi)
                if kind == "uniform"
                else math.exp(rng.uniform(math.log(lo), math.log(hi)))
            )
            return float(f"{v:.6g}")
    raise ConfigError(
        f"[random] {key}: a list of choices or {{ uniform = [lo, hi] }} / "
        "{ log_uniform = [lo, hi] } of finite numbers with lo < hi (lo > 0 for log_uniform), "
        f"not {_show(how)}"
    )


MAX_CONFIGS = 100_000
"""The most configurations a SPEC may name ([grid]'s product of list lengths, or [random]'s
samples): far beyond any real sweep, refused before one is built."""
MAX_CELLS = 100_000
"""The most cells (configurations x subjects) a sweep may hold."""
MAX_SIM_TRIALS = 100_000
"""The most simulated trials ([data] simulate's subjects x trials) a SPEC may ask for."""
MAX_TRIALS = 999  # trial-NN names and `record --trials` stop there
MAX_SEED = 2**32 - 1  # as the command line's --seed
MAX_DURATION_S = 86400.0
TABLES = ("data", "base", "grid", "random", "cv")


def _int(v: Any, name: str, lo: int, hi: int) -> int:
    """``v`` if it is an integer (not a bool) from ``lo`` to ``hi``; else one line naming
    the SPEC key ``name``."""
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{name}: an integer from {lo:,} to {hi:,}, not {_show(v)}")
    return v


def _table(doc: dict[str, Any], name: str) -> dict[str, Any]:
    """The SPEC's table ``[name]`` (empty when absent); anything but a table is refused."""
    t = doc.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(f"[{name}]: a table, not {_show(t)}")
    return t


def _data_spec(data: dict[str, Any], base_dir: Path | None) -> DataSpec:
    """The SPEC's ``[data]``: the simulated population, or a directory of recordings."""
    if set(data) - {"simulate", "recordings"} or ("simulate" in data) == ("recordings" in data):
        raise ConfigError("[data]: names either simulate = {...} or recordings = DIR")
    if "recordings" in data:
        rec = data["recordings"]
        if not isinstance(rec, str) or not rec or "\0" in rec:
            raise ConfigError(f"[data] recordings: a directory, not {_show(rec)}")
        p = Path(rec)
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        return DataSpec(recordings=str(p))
    sim = data["simulate"]
    if not isinstance(sim, dict) or set(sim) - {"subjects", "trials", "seed", "duration"}:
        raise ConfigError("[data] simulate: takes subjects, trials, seed and duration")
    from ...capture.sim.subjects import MAX_SUBJECTS

    sim = {"subjects": 3, "trials": 10, "seed": 1, "duration": None, **sim}
    _int(sim["subjects"], "[data] simulate.subjects", 1, MAX_SUBJECTS)
    _int(sim["trials"], "[data] simulate.trials", 2, MAX_TRIALS)
    _int(sim["seed"], "[data] simulate.seed", 0, MAX_SEED)
    if sim["subjects"] * sim["trials"] > MAX_SIM_TRIALS:
        raise ConfigError(
            f"[data] simulate: {sim['subjects']} subjects x {sim['trials']} trials, more than "
            f"the {MAX_SIM_TRIALS:,} trials a sweep may simulate"
        )
    d = sim["duration"]
    if d is not None and not (_finite(d) and 1.0 <= d <= MAX_DURATION_S):
        raise ConfigError(f"[data] simulate.duration: seconds, 1 to 86400, not {_show(d)}")
    return DataSpec(simulate=sim)


def _why(settings: dict[str, Any]) -> str | None:
    """Why ``settings`` make no learner configuration (None when they make one)."""
    try:
        learner_config(settings)
    except ConfigError as e:
        return str(e).removeprefix(f"configuration {settings}: ")
    return None


def _check_values(table: str, values: dict[str, list[Any]]) -> None:
    """Refuse, naming ``[table] key``, a value that makes no configuration on its own, and
    a value listed twice (the same configuration twice, or "all" and its 28 signals)."""
    for key, vs in values.items():
        seen: set[str] = set()
        for v in vs:
            why = _why({key: v})
            if why is not None:
                raise ConfigError(f"[{table}] {key} = {_show(v)}: {why}")
            text = json.dumps(_canonical(key, v), sort_keys=True)
            if text in seen:
                raise ConfigError(f"[{table}] {key}: {_show(v)} is listed twice")
            seen.add(text)


def _grid(grid: dict[str, Any], base: dict[str, Any]) -> list[dict[str, Any]]:
    """Every combination of ``[grid]``'s lists over ``base``, counted before one is built."""
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(f"[grid] {k}: a list of values, not {_show(v)}")
    n = math.prod(len(v) for v in grid.values())
    if n > MAX_CONFIGS:
        sizes = " x ".join(str(len(v)) for v in grid.values())
        raise ConfigError(
            f"[grid]: {n:,} configurations ({sizes}), more than the {MAX_CONFIGS:,} a sweep "
            "may hold"
        )
    _check_values("grid", grid)
    keys = list(grid)
    return [
        {**base, **dict(zip(keys, combo, strict=True))}
        for combo in itertools.product(*(grid[k] for k in keys))
    ]


def _random(rnd: dict[str, Any], base: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """``[random]``'s samples over ``base`` and the settings it draws."""
    rnd = dict(rnd)
    samples = _int(rnd.pop("samples", None), "[random] samples", 1, MAX_CONFIGS)
    seed = _int(rnd.pop("seed", 0), "[random] seed", 0, MAX_SEED)
    space = _flatten(rnd, "random")
    _overlap(space, base, "random")
    rng = np.random.default_rng(seed)
    configs = [
        {**base, **{k: _draw(k, how, rng) for k, how in space.items()}} for _ in range(samples)
    ]
    return configs, list(space)


def _overlap(swept: dict[str, Any], base: dict[str, Any], table: str) -> None:
    both = [k for k in swept if k in base]
    if both:
        raise ConfigError(f"[{table}] {both[0]}: also fixed in [base] (name it in one table)")


def _check_config(c: dict[str, Any], origin: dict[str, str], k: int) -> None:
    """Refuse configuration ``c`` (number ``k``, from 0) unless it makes a learner, naming
    the first setting that is bad on its own (and its table), else the whole configuration."""
    why = _why(c)
    if why is None:
        return
    for key, v in c.items():
        alone = _why({key: v})
        if alone is not None:
            raise ConfigError(f"[{origin[key]}] {key} = {_show(v)}: {alone}")
    raise ConfigError(f"configuration {k + 1} ({_show(c, 200)}): {why}")


def _cv(cv_doc: dict[str, Any]) -> EvalConfig:
    """The SPEC's ``[cv]`` (folds against trials is checked on the data, which ``--data``
    may replace)."""
    if set(cv_doc) - {"folds", "passes", "frozen_test"}:
        raise ConfigError("[cv]: takes folds, passes and frozen_test")
    folds = _int(cv_doc.get("folds", 10), "[cv] folds", 2, 1000)
    passes = _int(cv_doc.get("passes", 5), "[cv] passes", 1, 1000)
    frozen = cv_doc.get("frozen_test", False)
    if not isinstance(frozen, bool):
        raise ConfigError(f"[cv] frozen_test: true or false, not {_show(frozen)}")
    return EvalConfig(folds=folds, passes=passes, test_learning=not frozen)


def parse_spec(text: str, where: str = "SPEC", base_dir: Path | None = None) -> Spec:
    """A :class:`Spec` from TOML text; every value is checked, and every configuration
    built and checked, before any work. A bad SPEC is one :class:`ConfigError` line that
    starts with ``where`` and names the table and setting at fault."""
    try:
        return _parse(_toml(text), base_dir)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


def _toml(text: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML ({' '.join(str(e).split())})") from None
    except RecursionError:
        raise ConfigError("not valid TOML (nested too deeply)") from None
    except ValueError as e:  # an integer of more digits than Python converts
        raise ConfigError(f"not valid TOML ({' '.join(str(e).split())})") from None


def _parse(doc: dict[str, Any], base_dir: Path | None) -> Spec:
    unknown = sorted(set(doc) - set(TABLES))
    if unknown:
        raise ConfigError(f"unknown table [{unknown[0]}] (one of {', '.join(TABLES)})")
    if "data" not in doc:
        raise ConfigError("[data]: names either simulate = {...} or recordings = DIR")
    data_spec = _data_spec(_table(doc, "data"), base_dir)
    base = _flatten(_table(doc, "base"), "base")
    if ("grid" in doc) == ("random" in doc):
        raise ConfigError("name the configurations in [grid] or in [random]")
    if "grid" in doc:
        grid = _flatten(_table(doc, "grid"), "grid")
        _overlap(grid, base, "grid")
        configs = _grid(grid, base)
        swept = [k for k in grid if len(grid[k]) > 1]
        table = "grid"
    else:
        configs, swept = _random(_table(doc, "random"), base)
        table = "random"
    sim = data_spec.simulate
    if sim is not None and len(configs) * sim["subjects"] > MAX_CELLS:
        raise ConfigError(
            f"{len(configs):,} configurations x {sim['subjects']} subjects, more than the "
            f"{MAX_CELLS:,} cells a sweep may hold"
        )
    origin = {k: "base" if k in base else table for k in configs[0]}  # where each was named
    seen: set[str] = set()
    unique = []
    for k, c in enumerate(configs):
        _check_config(c, origin, k)  # refuse a bad value before any work
        c = {kk: _canonical(kk, v) for kk, v in c.items()}
        key = json.dumps(c, sort_keys=True)
        if key not in seen:
            seen.add(key)
            unique.append(c)
    cv = _cv(_table(doc, "cv"))
    return Spec(data_spec, tuple(unique), tuple(k for k in SETTINGS if k in swept), cv)


def check_cells(spec: Spec, n_subjects: int) -> None:
    """Refuse a sweep of more than :data:`MAX_CELLS` cells before its plan is built."""
    n = len(spec.configs) * n_subjects
    if n > MAX_CELLS:
        raise ConfigError(
            f"{len(spec.configs):,} configurations x {n_subjects:,} subjects, more than the "
            f"{MAX_CELLS:,} cells a sweep may hold"
        )


def load_spec(path: Path, data_dir: Path | None = None) -> Spec:
    """The SPEC in TOML file ``path`` (a regular file of at most :data:`TEXT_LIMIT` bytes);
    with ``data_dir``, over those recordings instead of the SPEC's data."""
    text = read_text(path, "a sweep SPEC", TEXT_LIMIT)
    spec = parse_spec(text, str(path), path.parent)
    if data_dir is not None:
        spec = dataclasses.replace(spec, data=DataSpec(recordings=str(data_dir)))
    return spec


# --- the data -------------------------------------------------------------------------------


def simulate(sim: dict[str, Any], out: Path, jobs: int, stop: Any = None) -> dict[str, list[Path]]:
    """Record the simulated population into ``out/<subject>/``; a trial already there is
    kept (the same seed gives the same bytes), one being recorded goes to a partial
    directory first, so an interrupted recording never leaves a short trial behind."""
    from ...capture.config import RecordConfig
    from ...capture.session import record_sim_trials, trial_path
    from ...capture.sim.subjects import population
    from ...capture.sim.world import SimConfig

    out = output_dir(out)
    subjects = {}
    for s in population(sim["subjects"], sim["seed"]):
        where = out / s.name
        configs = [
            RecordConfig(
                seed=sim["seed"],
                trial=k + 1,
                subject=s.name,
                session="sim-session",
                duration_s=None if sim["duration"] is None else float(sim["duration"]),
                fsync_interval_s=1.0,
                sim=dataclasses.replace(SimConfig(), user=s.user, subject_seed=s.seed),
            )
            for k in range(sim["trials"])
        ]
        paths = [trial_path(where, c.trial) for c in configs]
        todo = [c for c, p in zip(configs, paths, strict=True) if not p.exists()]
        if todo:
            if stop is not None and stop.is_set():
                raise RecordingError("stopped while recording the simulated subjects")
            partial = out / ".partial" / s.name
            done = record_sim_trials(todo, partial, force=True, jobs=jobs)
            where.mkdir(parents=True, exist_ok=True)
            for path, res in done:
                if res.reason != "stopped":
                    os.replace(path, where / Path(path).name)
            if len(done) < len(todo) or any(r.reason == "stopped" for _, r in done):
                raise RecordingError("stopped while recording the simulated subjects")
        subjects[s.name] = paths
    shutil.rmtree(out / ".partial", ignore_errors=True)
    return subjects


def recorded_subjects(root: Path) -> dict[str, list[Path]]:
    """DIR/<subject>/*.mcap (one subject a directory), or DIR/*.mcap for one subject.

    Every recording must be a regular file (a FIFO, a device or a symlink to one is
    refused, naming it, before anything reads it: hashing it would block or never end)."""
    from ..evaluate import recordings_in

    if not root.is_dir():
        raise ReadError(f"{root}: not a directory of recordings")
    subdirs = sorted(d for d in root.iterdir() if d.is_dir() and any(d.glob("*.mcap")))
    direct = [p for p in root.glob("*.mcap") if not p.name.startswith("predictions")]
    if subdirs and direct:
        raise ReadError(f"{root}: recordings both in the directory and in subject directories")
    if direct:
        found = {root.name: recordings_in([root])}
    elif not subdirs:
        raise ReadError(f"{root}: no .mcap recordings in it or in its subject directories")
    else:
        found = {d.name: recordings_in([d]) for d in subdirs}
    for files in found.values():
        for f in files:
            check_regular(f, "a recording")
    return found


def load_slim(path: Path) -> Any:
    """A recording as cross-validation reads it (a task: the workers read in parallel)."""
    from ...replay.recording import load

    return slim(load(path))


def slim(trial: Any) -> Any:
    """A trial without what cross-validation never reads (EMG, servo registers, events)."""
    return dataclasses.replace(
        trial,
        emg=None,
        emg_first_index=None,
        emg_gaps=None,
        emg_block_time_ns=None,
        servo_registers=None,
        events=[],
        predictions=None,
    )


# --- one cell -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """One configuration on one subject: what a worker needs (small: data by handle)."""

    config: int  # index in the SPEC's configurations
    settings: dict[str, Any]
    subject: str
    key: str
    data: Shared  # the subject's trials (slimmed)
    cv: EvalConfig


_PREPARED: OrderedDict[tuple[str, str, float], Any] = OrderedDict()
"""Encoded trials in this worker, by data, tile coder and gamma (the most recent few)."""


def _prepared(cell: Cell, learner: LearnerConfig) -> Any:
    key = (cell.data.key, json.dumps(learner.tiles.to_dict(), sort_keys=True), learner.gamma)
    if key not in _PREPARED:
        _PREPARED[key] = prepare(resolve(cell.data), learner, cell.cv)
        while len(_PREPARED) > 4:
            _PREPARED.popitem(last=False)
    _PREPARED.move_to_end(key)
    return _PREPARED[key]


def _block(ranks: list[int], costs: tuple[float, ...]) -> dict[str, Any]:
    h = sw.rank_histogram(np.asarray(ranks, dtype=np.int64))
    n = int(h.sum())
    return {
        "switching_cases": n,
        "ranked_1": int(h[0]),
        "ranked_2": int(h[1]),
        "ranked_3": int(h[2]),
        "first_rank_pct": round(100.0 * h[0] / n, 6) if n else None,
        "expected_transition_s": round(sw.expected_transition_s(h, costs), 9) if n else None,
    }


def fold_rows(cell: Cell, learner: LearnerConfig, folds: list[FoldResult]) -> list[dict]:
    """One row per fold: the settings, the learned order's metrics, every other order's."""
    costs = cell.cv.switch_cost_s
    cases = [sw.SwitchingCase(cur, nxt, t) for f in folds for (_i, cur, nxt, t) in f.cases]
    best_order, _ = sw.best_fixed_order(cases, costs)  # over all test cases, as evaluate does
    data = resolve(cell.data)
    rows = []
    for f in folds:
        row: dict[str, Any] = {"config": cell.config, **settings_columns(cell.settings)}
        row["step_size"] = learner.step_size
        row["subject"] = cell.subject
        row["fold"] = f.fold
        row["test_trials"] = ",".join(data[i].name for i in f.test)
        by_row = dict(f.ranks)
        by_row["best_fixed"] = [
            sw.fixed_rank(best_order, cur, nxt) for (_i, cur, nxt, _t) in f.cases
        ]
        learned = _block(by_row["learned"], costs)
        row.update(learned)
        row["final_error"] = round(float(f.errors[-1]), 12)
        for name in ROWS[1:]:
            b = _block(by_row[name], costs)
            for m in (
                "ranked_1",
                "ranked_2",
                "ranked_3",
                "first_rank_pct",
                "expected_transition_s",
            ):
                row[f"{name}_{m}"] = b[m]
        row["cell"] = cell.key
        rows.append(row)
    return rows


def run_cell(cell: Cell) -> list[dict[str, Any]]:
    """Cross-validate one configuration on one subject (in a worker)."""
    learner = learner_config(cell.settings)
    data = _prepared(cell, learner)
    if cell.cv.folds > len(data):
        raise ConfigError(
            f"{cell.subject}: {cell.cv.folds} folds of {len(data)} trials: at most one per trial"
        )
    folds = cross_validate(data, learner, cell.cv, jobs=1)
    return fold_rows(cell, learner, folds)


def settings_columns(settings: dict[str, Any]) -> dict[str, Any]:
    """Every setting of a cell, the paper's value where the SPEC names none."""
    lc = learner_config(settings)
    out: dict[str, Any] = {k: getattr(lc, k) for k in LEARNER_KEYS}
    for k in TILE_KEYS:
        out[k] = getattr(lc.tiles, k.removeprefix("tiles."))
    out["signals"] = signals_name(settings.get("signals", "all"))
    return out


def schema() -> dict[str, Any]:
    """The table's columns and types, fixed so that cells concatenate whatever they hold."""
    import polars as pl

    s: dict[str, Any] = {"config": pl.Int64}
    s.update(gamma=pl.Float64, lambda_=pl.Float64, alpha=pl.Float64, trace=pl.String)
    s.update(trace_decay=pl.String, algorithm=pl.String)
    s.update({"tiles.n_bins": pl.Int64, "tiles.n_tilings": pl.Int64, "tiles.bias": pl.Boolean})
    s.update({"tiles.seed": pl.Int64, "signals": pl.String, "step_size": pl.Float64})
    s.update(subject=pl.String, fold=pl.Int64, test_trials=pl.String)
    s.update(switching_cases=pl.Int64, ranked_1=pl.Int64, ranked_2=pl.Int64, ranked_3=pl.Int64)
    s.update(first_rank_pct=pl.Float64, expected_transition_s=pl.Float64)
    s.update(final_error=pl.Float64)
    for name in ROWS[1:]:
        for m in ("ranked_1", "ranked_2", "ranked_3"):
            s[f"{name}_{m}"] = pl.Int64
        s[f"{name}_first_rank_pct"] = pl.Float64
        s[f"{name}_expected_transition_s"] = pl.Float64
    s["cell"] = pl.String
    return s


def cell_key(settings: dict[str, Any], subject: str, hashes: list[str], cv: EvalConfig) -> str:
    text = json.dumps(
        {
            "learner": learner_config(settings).to_dict(),
            "signals": signals_name(settings.get("signals", "all")),
            "subject": subject,
            "recordings": hashes,
            "cv": _cv_dict(cv),
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# --- the sweep ------------------------------------------------------------------------------


@dataclass
class SweepResult:
    cells: int  # in the SPEC
    done: int  # finished (now or before)
    skipped: int  # found finished
    failed: list[tuple[str, str]]  # (cell, error)
    stopped: bool
    table: Path
    rows: int


def sweep_outputs(spec: Spec) -> list[str]:
    """The files a sweep of ``spec`` writes at the top of OUT (its cells are in CELLS)."""
    figs = [f"fig-{s.replace('.', '-')}.png" for s in spec.swept]
    return [SPEC_COPY, TABLE, SUMMARY, *figs]


def check_out(out: Path, spec: Spec, force: bool) -> bool:
    """Before any work: whether OUT holds this SPEC's sweep (then it is resumed).

    Otherwise another SPEC's sweep is replaced only with ``force``, and a file where the
    sweep writes that the sweep did not make (see :mod:`dynswitch.outputs`) is overwritten
    only with ``force``; with ``force`` the earlier sweep's files (those OUT's manifest
    lists) are deleted, nothing else. A symlink or other non-regular file where an output
    goes is refused, ``force`` or not. Returns whether the sweep is resumed."""
    names = sweep_outputs(spec)
    for name in names:
        check_output(out / name, force=True)
    check_inner_dir(out, CELLS)
    copy = out / SPEC_COPY
    if copy.exists():
        try:
            old = json.loads(read_text(copy, "a sweep's SPEC copy", TEXT_LIMIT))
        except (DynswitchError, ValueError):
            old = None
        if old == spec.to_dict():
            return True
        if not force:
            raise ConfigError(
                f"{out} holds a sweep of another SPEC; use --force to replace it, or another --out"
            )
    for name in names:
        if not owned(out, out / name):
            check_output(out / name, force)
    if force:
        remove_owned(out, "sweep")
    return False


def finished_cell(path: Path, key: str) -> Any:
    """The table at ``path`` if it holds the finished cell ``key`` (the sweep's schema, every
    row that cell's), else None. Anything else there (truncated, empty, another cell's, not
    a table) is not finished; a warning names it."""
    import polars as pl

    if _lstat_kind(path) is None:
        return None
    try:
        with open_regular(path, "a sweep cell", None) as (f, _size):
            frame = pl.read_parquet(f)
        ok = dict(frame.schema) == schema() and frame.height > 0 and frame["cell"].eq(key).all()
    except Exception:  # noqa: BLE001 - any unreadable cell is recomputed, whatever broke
        ok = False
    if not ok:
        log.warning("%s is not a finished cell of this sweep; it is recomputed", path)
        return None
    return frame


def cell_finished(path: Path, key: str) -> bool:
    """Whether ``path`` holds the finished cell ``key`` (see :func:`finished_cell`)."""
    return finished_cell(path, key) is not None


def _lstat_kind(path: Path) -> int | None:
    try:
        return os.lstat(path).st_mode
    except OSError:
        return None


def _write_table(frame: Any, path: Path) -> None:
    """``frame`` as parquet at ``path``, whole or not at all (one line on a failed write)."""
    buf = io.BytesIO()
    frame.write_parquet(buf)
    write_atomic(path, buf.getvalue())


def run_sweep(
    spec: Spec,
    out: Path,
    engine: Engine,
    force: bool = False,
    stop: Any = None,
    on_status: Callable[[int, int, int, int], None] | None = None,
    jobs: int = 1,
) -> SweepResult:
    """Run (or resume) the sweep into ``out``; ``on_status(done, running, failed, total)``."""
    import polars as pl

    from ..provenance import sha256

    out = Path(out)
    check_out(out, spec, force)
    output_dir(out)
    made_cells = not (out / CELLS).exists()
    if spec.data.simulate is not None:
        subjects = simulate(spec.data.simulate, out / "data", jobs, stop)
    else:
        subjects = recorded_subjects(Path(spec.data.recordings or "."))
    check_cells(spec, len(subjects))
    for name, files in subjects.items():
        if len(files) < spec.cv.folds:
            raise ConfigError(
                f"{name}: {len(files)} recordings for {spec.cv.folds} folds: one fold at least "
                "per trial (fewer [cv] folds, or more trials)"
            )
    write_atomic(out / SPEC_COPY, (json.dumps(spec.to_dict(), indent=2) + "\n").encode())
    cells_dir = inner_dir(out, CELLS)
    own(out, "sweep", files=[out / SPEC_COPY], dirs=[cells_dir] if made_cells else [])
    hashes = {name: [sha256(p) for p in files] for name, files in subjects.items()}
    plan = [
        (k, settings, name, cell_key(settings, name, hashes[name], spec.cv))
        for k, settings in enumerate(spec.configs)
        for name in subjects
    ]
    todo = [c for c in plan if not cell_finished(cells_dir / f"{c[3]}.parquet", c[3])]
    skipped = len(plan) - len(todo)
    # the recordings are read by the workers, in parallel (reading is about a fifth of a
    # small sweep's work, and was the longest part that ran on one core), then shared
    names = sorted({c[2] for c in todo})
    paths = [p for name in names for p in subjects[name]]
    trials = iter(engine.map(load_slim, paths, stop=stop))
    shared: dict[str, Shared] = {}
    if not (stop is not None and stop.is_set()):
        for name in names:
            shared[name] = engine.share([next(trials) for _ in subjects[name]])
    cells = [Cell(k, s, name, key, shared[name], spec.cv) for k, s, name, key in todo if shared]
    failed: list[tuple[str, str]] = []
    finished = skipped

    def status(done: int, running: int, nfailed: int) -> None:
        if on_status is not None:
            on_status(skipped + done, running, nfailed, len(plan))

    status(0, 0, 0)
    # the cells are listed as the sweep's in batches, each a quarter as large as the list
    # so far (a manifest written once a cell would cost time quadratic in the cells); one
    # written and not yet listed when the sweep is killed is read back and listed on rerun
    todo_keys = {c[3] for c in todo}
    unlisted = [cells_dir / f"{c[3]}.parquet" for c in plan if c[3] not in todo_keys]
    listed = 0
    try:
        for i, rows, error in engine.imap(run_cell, cells, stop=stop, on_status=status):
            cell = cells[i]
            if error is not None:
                failed.append((f"config {cell.config} on {cell.subject}", f"{error}"))
                continue
            frame = pl.DataFrame(rows, schema=schema(), orient="row")
            path = cells_dir / f"{cell.key}.parquet"
            _write_table(frame, path)  # a cell is there whole or not at all
            unlisted.append(path)
            if len(unlisted) >= max(16, listed // 4):
                own(out, "sweep", files=unlisted)
                listed, unlisted = listed + len(unlisted), []
            finished += 1
    finally:
        if unlisted:
            own(out, "sweep", files=unlisted)
    stopped = stop is not None and stop.is_set()
    table = consolidate(out, plan)
    if not stopped and not failed:
        write_summary(out, spec, table, getattr(engine, "warnings", []))
        own(out, "sweep", files=[out / n for n in sweep_outputs(spec) if (out / n).exists()])
    return SweepResult(len(plan), finished, skipped, failed, stopped, out / TABLE, table.height)


def consolidate(out: Path, plan: list[tuple[int, dict, str, str]]) -> Any:
    """results.parquet from the finished cells of ``plan``, in configuration, subject, fold
    order (whatever order they finished in)."""
    import polars as pl

    frames = []
    for k, _settings, _name, key in plan:
        f = finished_cell(out / CELLS / f"{key}.parquet", key)  # read once, checked
        if f is not None:
            frames.append(f.with_columns(pl.lit(k, dtype=pl.Int64).alias("config")))
    table = pl.concat(frames, how="vertical") if frames else pl.DataFrame(schema=schema())
    order = {name: j for j, name in enumerate(dict.fromkeys(p[2] for p in plan))}
    table = (
        table.with_columns(
            pl.col("subject").replace_strict(order, return_dtype=pl.Int64).alias("_s")
        )
        .sort(["config", "_s", "fold"])
        .drop("_s")
    )
    _write_table(table, out / TABLE)
    own(out, "sweep", files=[out / TABLE])
    return table


# --- summary and figures ----------------------------------------------------------------------

RESAMPLES = 2000


def pooled(table: Any, costs: tuple[float, ...], seed: int = 0) -> list[dict[str, Any]]:
    """Per configuration: every order's ranked-first share and E[T] pooled over subjects and
    folds, with a 95% bootstrap interval over test folds (a fold of a subject is the unit)."""
    out = []
    for (k,), g in table.group_by(["config"], maintain_order=True):
        line: dict[str, Any] = {"config": int(k)}
        for name in ROWS:
            p = "" if name == "learned" else f"{name}_"
            h = np.stack([g[f"{p}ranked_{r}"].to_numpy() for r in (1, 2, 3)], axis=1)
            first, expected = ci.statistics(h.sum(axis=0), costs)
            w = ci.resample_weights(h.shape[0], RESAMPLES, seed)
            bf, be = ci.statistics(w @ h, costs)
            line[name] = {
                "cases": int(h.sum()),
                "first_rank_pct": float(first),
                "expected_transition_s": float(expected),
                "first_rank_pct_ci95": ci.interval(bf),
                "expected_transition_s_ci95": ci.interval(be),
            }
        out.append(line)
    return out


def _fmt(v: float, lohi: list[float] | None, digits: int) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    s = f"{v:.{digits}f}"
    return s if lohi is None else f"{s} [{lohi[0]:.{digits}f}, {lohi[1]:.{digits}f}]"


def write_summary(out: Path, spec: Spec, table: Any, warnings: Sequence[str] = ()) -> None:
    """summary.md (configurations ranked by the learned order's E[T]) and the figures;
    ``warnings``, what the workers logged (damaged recordings, ...), listed at its end."""
    if table.height == 0:
        return
    costs = spec.cv.switch_cost_s
    lines_by = pooled(table, costs)
    best_base = {}
    for line in lines_by:
        cands = [
            (-line[b]["first_rank_pct"], line[b]["expected_transition_s"], b)
            for b in bl.BASELINES
            if line[b]["cases"]
        ]
        best_base[line["config"]] = min(cands)[2] if cands else None
    ranked = sorted(
        lines_by,
        key=lambda ln: (
            ln["learned"]["expected_transition_s"],
            -ln["learned"]["first_rank_pct"],
            ln["config"],
        ),
    )
    subjects = list(dict.fromkeys(table["subject"].to_list()))
    shown = list(spec.swept) or ["gamma", "lambda_"]
    mode = "learning" if spec.cv.test_learning else "frozen"
    md = [
        "# Sweep",
        "",
        f"{len(spec.configs)} configurations x {len(subjects)} subjects x {spec.cv.folds} folds "
        f"({spec.cv.passes} passes, test trials {mode}). "
        "Each configuration's switching cases are pooled over subjects and folds; 95% bootstrap "
        f"intervals resample the test folds ({RESAMPLES} resamples, seed 0). Ranked by the learned "
        "order's expected transition time E[T] (lower is better).",
        "",
        "| rank | config | "
        + " | ".join(shown)
        + " | cases | learned ranked first (%) | learned E[T] (s) | best baseline | its E[T] (s) "
        "| expert E[T] (s) |",
        "|---|---|" + "---|" * len(shown) + "---|---|---|---|---|---|",
    ]
    settings = {k: c for k, c in enumerate(spec.configs)}
    for r, ln in enumerate(ranked, 1):
        k = ln["config"]
        cols = settings_columns(settings[k])
        vals = " | ".join(str(cols[s]) for s in shown)
        a = ln["learned"]
        b = best_base[k]
        bb = ln[b] if b else None
        base_t = (
            _fmt(bb["expected_transition_s"], bb["expected_transition_s_ci95"], 3) if bb else "n/a"
        )
        md.append(
            f"| {r} | {k} | {vals} | {a['cases']} | "
            f"{_fmt(a['first_rank_pct'], a['first_rank_pct_ci95'], 1)} | "
            f"{_fmt(a['expected_transition_s'], a['expected_transition_s_ci95'], 3)} | "
            f"{b or 'n/a'} | "
            f"{base_t} | "
            f"{_fmt(ln['expert']['expected_transition_s'], None, 3)} |"
        )
    md += [
        "",
        "Best configuration per subject (learned E[T], pooled over its folds):",
        "",
        "| subject | config | " + " | ".join(shown) + " | learned E[T] (s) | ranked first (%) |",
        "|---|---|" + "---|" * len(shown) + "---|---|",
    ]
    for s in subjects:
        per = pooled(table.filter(table["subject"] == s), costs)
        best = min(per, key=lambda ln: (ln["learned"]["expected_transition_s"], ln["config"]))
        cols = settings_columns(settings[best["config"]])
        md.append(
            f"| {s} | {best['config']} | "
            + " | ".join(str(cols[x]) for x in shown)
            + f" | {best['learned']['expected_transition_s']:.3f} | "
            f"{best['learned']['first_rank_pct']:.1f} |"
        )
    figs = draw(out, spec, lines_by)
    if figs:
        md += ["", "Figures: " + ", ".join(f"[{f}]({f})" for f in figs)]
    if warnings:
        md += ["", "## Warnings", "", *(f"- {w}" for w in warnings)]
    md.append("")
    write_atomic(out / SUMMARY, "\n".join(md).encode())


def _finite_mean(values: list[float | None]) -> float:
    """The mean of the finite values (NaN when there are none: a level whose configurations
    met no switching case is drawn as a gap, without numpy's warning of an empty mean)."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def draw(out: Path, spec: Spec, lines_by: list[dict[str, Any]]) -> list[str]:
    """fig-SETTING.png for each swept setting: each metric of the learned order against the
    setting (a point per configuration, the line through their means), the expert order and
    the best baseline for reference."""
    from ..figures import _plt, save_png

    plt = _plt()
    names = []
    for setting in spec.swept:
        values = [settings_columns(c)[setting] for c in spec.configs]
        levels = sorted(set(values), key=lambda v: (isinstance(v, str), v))
        pos = {v: j for j, v in enumerate(levels)}
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
        for ax, metric, label in (
            (axes[0], "first_rank_pct", "ranked first (%)"),
            (axes[1], "expected_transition_s", "E[T] (s)"),
        ):
            xs = [pos[values[ln["config"]]] for ln in lines_by]
            ys = [ln["learned"][metric] for ln in lines_by]
            ax.scatter(xs, ys, s=14, alpha=0.6, label="learned (a configuration)")
            means = [
                _finite_mean([y for x, y in zip(xs, ys, strict=True) if x == j])
                for j in range(len(levels))
            ]
            ax.plot(range(len(levels)), means, "-o", color="C0", label="mean")
            for ref, colour in (("expert", "C3"), ("baseline_previous_current", "C2")):
                if ref in lines_by[0]:
                    ax.axhline(lines_by[0][ref][metric], color=colour, ls="--", lw=1, label=ref)
            ax.set_xticks(range(len(levels)), [str(v) for v in levels], rotation=20)
            ax.set_xlabel(setting)
            ax.set_ylabel(label)
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        name = f"fig-{setting.replace('.', '-')}.png"
        save_png(fig, out / name, dpi=100)
        names.append(name)
    return names
