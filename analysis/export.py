"""`dynswitch export`: recordings as Parquet tables (polars), units in the file metadata.

One directory per recording, one table per topic: ``signals``, ``servos`` (one row per servo
per step), ``emg`` (one row per sample), ``control``, ``events`` and, where a learner ran or a
predictions file is given, ``predictions``. Each Parquet file's key-value metadata holds
``units`` (column -> unit, JSON) and ``source`` (the recording's name).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl

from ..capture import ax12
from ..outputs import check_not_inputs, output_dir, replacing
from ..replay.recording import PredictionTrack, Trial, load, load_predictions
from ..schemas import catalogue, topics
from ..schemas.errors import RecordingError
from .provenance import check_predictions_for

TABLES = ("signals", "servos", "emg", "control", "events", "predictions")


def _write(df: pl.DataFrame, path: Path, units: dict[str, str], source: str) -> None:
    with replacing(path) as tmp:
        try:
            df.write_parquet(
                tmp, metadata={"units": json.dumps(units, sort_keys=True), "source": source}
            )
        except pl.exceptions.PolarsError as e:
            # polars reports a failed write (a full disk) as its own error, not an OSError
            reason = str(e).splitlines()[0].rsplit("IO error: ", 1)[-1]
            raise RecordingError(f"cannot write {path}: {reason}") from None


def export_trial(
    trial: Trial, out_dir: Path, predictions: Path | PredictionTrack | None = None
) -> list[Path]:
    """Write the tables of one decoded recording into ``out_dir``; returns the paths.
    ``predictions`` (a file or its decoded track) must have been made from this recording."""
    output_dir(out_dir)
    src = trial.name
    written = []
    base = {"log_time_ns": trial.log_time_ns, "step": trial.step}
    units = {"log_time_ns": "ns since the Unix epoch", "step": "50 Hz step"}

    cols = dict(base)
    cols["valid"] = trial.valid
    u = dict(units)
    for k, s in enumerate(catalogue.SIGNALS):
        cols[s.name] = trial.raw[:, k]
        u[s.name] = s.unit
        cols[f"{s.name}_normalised"] = trial.signals[:, k]
        u[f"{s.name}_normalised"] = "1 (known range mapped to [0, 1])"
    for j, name in enumerate(catalogue.JOINTS):
        cols[f"{name}_activity"] = trial.activity[:, j]
        u[f"{name}_activity"] = "1 (joint moving)"
    p = out_dir / "signals.parquet"
    _write(pl.DataFrame(cols), p, u, src)
    written.append(p)

    if trial.servo_registers is not None:
        regs = trial.servo_registers
        T = trial.steps
        joint = np.tile(np.arange(4), T)
        speed = np.vectorize(ax12.decode_signed, otypes=[np.int64])(regs[:, :, 1].ravel())
        load_ = np.vectorize(ax12.decode_signed, otypes=[np.int64])(regs[:, :, 2].ravel())
        df = pl.DataFrame(
            {
                "log_time_ns": np.repeat(trial.log_time_ns, 4),
                "step": np.repeat(trial.step, 4),
                "joint": [catalogue.JOINTS[j] for j in joint],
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
        p = out_dir / "servos.parquet"
        _write(
            df,
            p,
            {
                **units,
                "present_position": "ax12_unit (0.29 deg)",
                "position_rad": "rad",
                "present_speed": "ax12_speed_unit (0.111 rpm), signed",
                "velocity_rad_s": "rad/s",
                "present_load": "ax12_load_unit (0.1 % of max torque), signed",
                "voltage_v": "V",
                "temperature_c": "degC",
                "error_bits": "AX-12 status error byte",
            },
            src,
        )
        written.append(p)

    if trial.emg is not None:
        n_blocks = trial.emg_first_index.shape[0]
        per = trial.emg.shape[1] // max(n_blocks, 1)
        index = (trial.emg_first_index[:, None] + np.arange(per)[None, :]).ravel()
        t = (
            trial.emg_block_time_ns[:, None]
            + np.round(np.arange(per) * 1e9 / trial.emg_rate_hz).astype(np.int64)[None, :]
        ).ravel()
        cols = {"sample_index": index, "time_ns": t}
        for c, name in enumerate(trial.emg_channels):
            cols[name] = trial.emg[c]
        p = out_dir / "emg.parquet"
        _write(
            pl.DataFrame(cols),
            p,
            {
                "sample_index": f"sample at {trial.emg_rate_hz:g} Hz",
                "time_ns": "ns since the Unix epoch (block time + sample offset)",
                **{n: "V at the DAQ input" for n in trial.emg_channels},
            },
            src,
        )
        written.append(p)

    df = pl.DataFrame(
        {
            **base,
            "selected_joint": [catalogue.JOINTS[j] if j >= 0 else None for j in trial.selected],
            "switching_order": [
                [catalogue.JOINTS[j] for j in row if j >= 0] for row in trial.order_in_force
            ],
            "switch_presses": trial.presses,
            **{
                f"{n}_velocity_cmd_rad_s": trial.velocity[:, j]
                for j, n in enumerate(catalogue.JOINTS)
            },
            "lateness_ns": trial.lateness_ns,
            "overruns": trial.overruns,
        }
    )
    p = out_dir / "control.parquet"
    _write(
        df,
        p,
        {
            **units,
            "lateness_ns": "ns",
            **{f"{n}_velocity_cmd_rad_s": "rad/s" for n in catalogue.JOINTS},
        },
        src,
    )
    written.append(p)

    ev = trial.events
    df = pl.DataFrame(
        {
            "log_time_ns": [e[0] for e in ev],
            "step": [e[1] for e in ev],
            "kind": [e[2] for e in ev],
            "ball": [e[3] for e in ev],
            "text": [e[4] for e in ev],
        },
        schema={
            "log_time_ns": pl.Int64,
            "step": pl.Int64,
            "kind": pl.String,
            "ball": pl.Int64,
            "text": pl.String,
        },
    )
    p = out_dir / "events.parquet"
    _write(df, p, {"log_time_ns": units["log_time_ns"]}, src)
    written.append(p)

    if predictions is not None:
        pr = (
            predictions
            if isinstance(predictions, PredictionTrack)
            else load_predictions(predictions)
        )
        check_predictions_for(trial.path, pr)
        keep = np.isin(pr.log_time_ns, trial.log_time_ns)
        cols = {"log_time_ns": pr.log_time_ns[keep], "step": pr.step[keep]}
        for j, n in enumerate(catalogue.JOINTS):
            cols[f"{n}_prediction"] = pr.prediction[keep, j]
            cols[f"{n}_normalised"] = pr.normalised[keep, j]
        cols["switching_order"] = [
            [catalogue.JOINTS[j] for j in row if j >= 0] for row in pr.order[keep]
        ]
        p = out_dir / "predictions.parquet"
        _write(
            pl.DataFrame(cols),
            p,
            {
                "log_time_ns": units["log_time_ns"],
                **{f"{n}_normalised": "p (1 - gamma)" for n in catalogue.JOINTS},
            },
            src,
        )
        written.append(p)
    return written


def export(
    files: list[Path], out_dir: Path, predictions: Path | None = None, force: bool = False
) -> dict[str, list[Path]]:
    """Export every recording to ``out_dir/<name>/``; refuses to overwrite without force,
    to write over an input, and predictions made from another recording."""
    if out_dir.exists() and not out_dir.is_dir():
        raise RecordingError(f"{out_dir} exists and is not a directory")
    tables = [out_dir / f.stem / f"{t}.parquet" for f in files for t in TABLES]
    check_not_inputs(tables, [*files, predictions])
    for f in files:
        d = out_dir / f.stem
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
        out[f.name] = export_trial(trial, out_dir / f.stem, track)
    return out
