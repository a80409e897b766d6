"""`dynswitch export`: recordings as Parquet tables, typed as analysts expect.

One directory per recording, one table per topic: ``signals``, ``servos`` (one row per servo
per step), ``emg`` (one row per sample), ``control``, ``events`` and, where a learner ran or a
predictions file is given, ``predictions``.

Types: every table's ``log_time`` is ``Datetime("ns", "UTC")`` (the rig's step clock; the
exact nanoseconds of the recording) and ``time`` is a ``Duration("ns")`` since the trial's
first step; joints are ``Enum(["shoulder", "elbow", "wrist", "hand"])`` (switching orders a
list of them), which Arrow readers see as an ordered dictionary.

Units: each column's unit is in its Arrow field metadata under ``unit``
(``pyarrow.parquet.read_table(f).schema.field(name).metadata[b"unit"]``), and all of them as
JSON under ``units`` in the file's key-value metadata, with ``source`` (the recording's name):
``json.loads(polars.read_parquet_metadata(f)["units"])[name]``; pyarrow shows both in
``read_table(f).schema.metadata`` too.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl

from ..outputs import (
    check_distinct,
    check_inner_dir,
    check_not_inputs,
    check_output,
    inner_dir,
    output_dir,
    replacing,
)
from ..replay.recording import PredictionTrack, Trial, load, load_predictions
from ..schemas import ax12, catalogue, topics
from ..schemas.errors import RecordingError
from .provenance import check_predictions_for

if TYPE_CHECKING:
    import pyarrow as pa

TABLES = ("signals", "servos", "emg", "control", "events", "predictions")
JOINT = pl.Enum(list(catalogue.JOINTS))
"""The joints as a polars type, in the catalogue's order."""
TIME_UNITS = {
    "log_time": "ns, UTC (the rig's step clock)",
    "time": "ns since the trial's first step",
}


def times(log_time_ns: np.ndarray, t0_ns: int) -> dict[str, pl.Series]:
    """``log_time`` (Datetime ns UTC) and ``time`` (Duration ns since ``t0_ns``)."""
    t = np.asarray(log_time_ns, dtype=np.int64)
    return {
        "log_time": pl.Series("log_time", t, dtype=pl.Int64).cast(pl.Datetime("ns", "UTC")),
        "time": pl.Series("time", t - np.int64(t0_ns), dtype=pl.Int64).cast(pl.Duration("ns")),
    }


def _joints(codes: np.ndarray) -> pl.Series:
    names = [catalogue.JOINTS[j] if 0 <= j < len(catalogue.JOINTS) else None for j in codes]
    return pl.Series(names, dtype=JOINT)


def _orders(rows: np.ndarray) -> pl.Series:
    out = [[catalogue.JOINTS[j] for j in row if j >= 0] for row in rows]
    return pl.Series(out, dtype=pl.List(JOINT))


def arrow_table(df: pl.DataFrame, units: dict[str, str], source: str) -> pa.Table:
    """The frame as an Arrow table with each column's unit in its field metadata
    (``unit``) and the units (JSON) and ``source`` in the schema's metadata."""
    import pyarrow as pa

    unknown = set(units) - set(df.columns)
    if unknown:
        raise ValueError(f"units for columns the table does not have: {sorted(unknown)}")
    table = df.to_arrow()
    fields = []
    for f in table.schema:
        if f.name in units:
            f = f.with_metadata({**(f.metadata or {}), b"unit": units[f.name].encode()})
        fields.append(f)
    meta = {"units": json.dumps(units, sort_keys=True), "source": source}
    return pa.Table.from_arrays(table.columns, schema=pa.schema(fields, metadata=meta))


def _write(df: pl.DataFrame, path: Path, units: dict[str, str], source: str) -> None:
    """Write ``df`` as Parquet (zstd): polars makes the Arrow data, pyarrow writes it with
    its schema, so that the field and schema metadata reach every reader (polars drops the
    schema's metadata of a table with an Enum column)."""
    import pyarrow.parquet as pq

    table = arrow_table(df, units, source)
    with replacing(path) as tmp:
        try:
            pq.write_table(table, tmp, compression="zstd")
        except OSError as e:
            # pyarrow's message: "... Detail: [errno 28] No space left on device"
            reason = e.strerror or str(e).rsplit("] ", 1)[-1] or type(e).__name__
            raise RecordingError(f"cannot write {path}: {reason}") from None


_STEP_UNITS = {**TIME_UNITS, "step": "50 Hz step"}
_JOINT_UNIT = "joint (Enum: shoulder, elbow, wrist, hand)"
_ORDER_UNIT = "joints, the one offered first leftmost"


def export_trial(
    trial: Trial, out_dir: Path, predictions: Path | PredictionTrack | None = None
) -> list[Path]:
    """Write the tables of one decoded recording into ``out_dir``; returns the paths.
    ``predictions`` (a file or its decoded track) must have been made from this recording."""
    output_dir(out_dir)
    src = trial.name
    t0 = int(trial.log_time_ns[0]) if trial.steps else 0
    base = {**times(trial.log_time_ns, t0), "step": trial.step}
    written = [_signals_table(trial, out_dir, base, src)]
    if trial.servo_registers is not None:
        written.append(_servos_table(trial, out_dir, t0, src))
    if trial.emg is not None:
        written.append(_emg_table(trial, out_dir, t0, src))
    written.append(_control_table(trial, out_dir, base, src))
    written.append(_events_table(trial, out_dir, t0, src))
    if predictions is not None:
        written.append(_predictions_table(trial, out_dir, predictions, t0, src))
    return written


def _table(out_dir: Path, name: str, df: pl.DataFrame, units: dict[str, str], src: str) -> Path:
    """Write ``df`` as ``out_dir/<name>.parquet``; returns its path."""
    p = out_dir / f"{name}.parquet"
    _write(df, p, units, src)
    return p


def _signals_table(trial: Trial, out_dir: Path, base: dict[str, Any], src: str) -> Path:
    """The 32 signals, raw and normalised, validity and the joints' activity, a row a step."""
    cols = dict(base)
    cols["valid"] = trial.valid
    u = {**_STEP_UNITS, "valid": "bool (every signal of the step valid)"}
    for k, s in enumerate(catalogue.SIGNALS):
        cols[s.name] = trial.raw[:, k]
        u[s.name] = s.unit
        cols[f"{s.name}_normalised"] = trial.signals[:, k]
        u[f"{s.name}_normalised"] = "1 (known range mapped to [0, 1])"
    for j, name in enumerate(catalogue.JOINTS):
        cols[f"{name}_activity"] = trial.activity[:, j]
        u[f"{name}_activity"] = "1 (joint moving)"
    return _table(out_dir, "signals", pl.DataFrame(cols), u, src)


def _servos_table(trial: Trial, out_dir: Path, t0: int, src: str) -> Path:
    """The servos' registers, decoded into units, a row per servo per step."""
    regs = trial.servo_registers
    T = trial.steps
    joint = np.tile(np.arange(4), T)
    speed = np.vectorize(ax12.decode_signed, otypes=[np.int64])(regs[:, :, 1].ravel())
    load_ = np.vectorize(ax12.decode_signed, otypes=[np.int64])(regs[:, :, 2].ravel())
    df = pl.DataFrame(
        {
            **times(np.repeat(trial.log_time_ns, 4), t0),
            "step": np.repeat(trial.step, 4),
            "joint": _joints(joint),
            "present_position": regs[:, :, 0].ravel(),
            "position_rad": (regs[:, :, 0].ravel() - ax12.CENTRE) * ax12.RAD_PER_UNIT,
            "present_speed": speed,
            "velocity_rad_s": speed * ax12.RAD_S_PER_SPEED_UNIT,
            "present_load": load_,
            "voltage_v": regs[:, :, 3].ravel() / 10.0,
            "temperature_c": regs[:, :, 4].ravel().astype(np.float64),
            "moving": regs[:, :, 5].ravel().astype(bool),
            "error_bits": regs[:, :, 6].ravel(),
            "ok": regs[:, :, 7].ravel().astype(bool),
        }
    )
    units = {
        **_STEP_UNITS,
        "joint": _JOINT_UNIT,
        "present_position": "ax12_unit (0.29 deg)",
        "position_rad": "rad",
        "present_speed": "ax12_speed_unit (0.111 rpm), signed",
        "velocity_rad_s": "rad/s",
        "present_load": "ax12_load_unit (0.1 % of max torque), signed",
        "voltage_v": "V",
        "temperature_c": "degC",
        "moving": "bool (register 46)",
        "error_bits": "AX-12 status error byte",
        "ok": "bool (the servo answered)",
    }
    return _table(out_dir, "servos", df, units, src)


def _emg_table(trial: Trial, out_dir: Path, t0: int, src: str) -> Path:
    """The EMG, a row a sample, each sample timed by its block's log time and its offset."""
    n_blocks = trial.emg_first_index.shape[0]
    per = trial.emg.shape[1] // max(n_blocks, 1)
    index = (trial.emg_first_index[:, None] + np.arange(per)[None, :]).ravel()
    t = (
        trial.emg_block_time_ns[:, None]
        + np.round(np.arange(per) * 1e9 / trial.emg_rate_hz).astype(np.int64)[None, :]
    ).ravel()
    cols = {"sample_index": index, **times(t, t0)}
    for c, name in enumerate(trial.emg_channels):
        cols[name] = trial.emg[c]
    units = {
        "sample_index": f"sample at {trial.emg_rate_hz:g} Hz",
        "log_time": "ns, UTC (the block's log time + the sample's offset in it)",
        "time": TIME_UNITS["time"],
        **{n: "V at the DAQ input" for n in trial.emg_channels},
    }
    return _table(out_dir, "emg", pl.DataFrame(cols), units, src)


def _control_table(trial: Trial, out_dir: Path, base: dict[str, Any], src: str) -> Path:
    """The selected joint, the list in force, presses, commanded velocities and timing."""
    df = pl.DataFrame(
        {
            **base,
            "selected_joint": _joints(trial.selected),
            "switching_order": _orders(trial.order_in_force),
            "switch_presses": trial.presses,
            **{
                f"{n}_velocity_cmd_rad_s": trial.velocity[:, j]
                for j, n in enumerate(catalogue.JOINTS)
            },
            "lateness_ns": trial.lateness_ns,
            "overruns": trial.overruns,
        }
    )
    units = {
        **_STEP_UNITS,
        "selected_joint": _JOINT_UNIT + ", null for none",
        "switching_order": _ORDER_UNIT + " (the selected joint)",
        "switch_presses": "presses detected in the step",
        "lateness_ns": "ns",
        "overruns": "steps",
        **{f"{n}_velocity_cmd_rad_s": "rad/s" for n in catalogue.JOINTS},
    }
    return _table(out_dir, "control", df, units, src)


def _events_table(trial: Trial, out_dir: Path, t0: int, src: str) -> Path:
    """The trial's events, a row each."""
    ev = trial.events
    df = pl.DataFrame(
        {
            **times(np.array([e[0] for e in ev], dtype=np.int64), t0),
            "step": pl.Series([e[1] for e in ev], dtype=pl.Int64),
            "kind": pl.Series([e[2] for e in ev], dtype=pl.String),
            "ball": pl.Series([e[3] for e in ev], dtype=pl.Int64),
            "text": pl.Series([e[4] for e in ev], dtype=pl.String),
        }
    )
    units = {**_STEP_UNITS, "kind": "event kind", "ball": "ball number (0: none)", "text": "text"}
    return _table(out_dir, "events", df, units, src)


def _predictions_table(
    trial: Trial, out_dir: Path, predictions: Path | PredictionTrack, t0: int, src: str
) -> Path:
    """The learner's predictions at the trial's steps, once they are shown to be made from
    this recording (a file is decoded first)."""
    pr = predictions if isinstance(predictions, PredictionTrack) else load_predictions(predictions)
    check_predictions_for(trial.path, pr)
    keep = np.isin(pr.log_time_ns, trial.log_time_ns)
    cols = {**times(pr.log_time_ns[keep], t0), "step": pr.step[keep]}
    for j, n in enumerate(catalogue.JOINTS):
        cols[f"{n}_prediction"] = pr.prediction[keep, j]
        cols[f"{n}_normalised"] = pr.normalised[keep, j]
    cols["switching_order"] = _orders(pr.order[keep])
    units = {
        **_STEP_UNITS,
        **{
            f"{n}_prediction": "1 (predicted discounted sum of future activity r_j)"
            for n in catalogue.JOINTS
        },
        **{f"{n}_normalised": "1: p (1 - gamma)" for n in catalogue.JOINTS},
        "switching_order": _ORDER_UNIT + " (the learner's order)",
    }
    return _table(out_dir, "predictions", pl.DataFrame(cols), units, src)


def export(
    files: list[Path],
    out_dir: Path,
    predictions: Path | None = None,
    force: bool = False,
    on_file: Callable[[Path], None] | None = None,
) -> dict[str, list[Path]]:
    """Export every recording to ``out_dir/<name>/``; refuses to overwrite without force,
    to write over an input, and predictions made from another recording. ``on_file`` is
    called with each recording once its tables are written."""
    if out_dir.exists() and not out_dir.is_dir():
        raise RecordingError(f"{out_dir} exists and is not a directory")
    tables = [out_dir / f.stem / f"{t}.parquet" for f in files for t in TABLES]
    check_not_inputs(tables, [*files, predictions])
    check_distinct([f.stem for f in files], "the recordings' names (OUT/<name>/)")
    for f in files:
        d = check_inner_dir(out_dir, f.stem)  # a symlinked trial directory: refused
        for t in TABLES:
            check_output(d / f"{t}.parquet", force=True)  # a FIFO or symlink: refused
        if not force and any((d / f"{t}.parquet").exists() for t in TABLES):
            raise RecordingError(f"{d} holds exported tables; use --force to overwrite them")
    track = None
    if predictions is not None:
        track = load_predictions(predictions)
        for f in files:
            check_predictions_for(f, track)
    output_dir(out_dir)
    out: dict[str, list[Path]] = {}
    for f in files:
        trial = load(f, required=(topics.SIGNALS, topics.CONTROL))
        out[f.name] = export_trial(trial, inner_dir(out_dir, f.stem), track)
        if on_file is not None:
            on_file(f)
    return out
