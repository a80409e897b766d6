import json

import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner

from dynswitch.cli import main
from dynswitch.replay.recording import load, load_predictions


def test_export_tables_hold_the_recording_with_units(short_trial, tmp_path):
    from dynswitch.analysis.predict import replay_predictions
    from dynswitch.learn import LearnerConfig, TileCoderConfig

    pred = tmp_path / "pred.mcap"
    replay_predictions(
        [short_trial], pred, LearnerConfig(tiles=TileCoderConfig(n_bins=4, n_tilings=2))
    )
    out = tmp_path / "pq"
    r = CliRunner().invoke(
        main, ["export", str(short_trial), "--parquet", str(out), "--predictions", str(pred)]
    )
    assert r.exit_code == 0, r.output
    d = out / short_trial.stem
    trial = load(short_trial)
    sig = pl.read_parquet(d / "signals.parquet")
    assert sig.height == trial.steps
    assert np.array_equal(sig["hand_force"].to_numpy(), trial.raw[:, 20])
    assert np.array_equal(sig["shoulder_position_normalised"].to_numpy(), trial.signals[:, 0])
    units = json.loads(pl.read_parquet_metadata(d / "signals.parquet")["units"])
    assert units["hand_force"] == "V" and units["shoulder_position"] == "ax12_unit"
    emg = pl.read_parquet(d / "emg.parquet")
    assert emg.height == 40 * trial.steps
    assert np.array_equal(emg["sample_index"].to_numpy(), np.arange(40 * trial.steps))
    assert np.array_equal(emg["emg_switch"].to_numpy(), trial.emg[2])
    # 2 kHz: consecutive samples 0.5 ms apart
    assert np.all(np.diff(emg["time_ns"].to_numpy()) == 500_000)
    srv = pl.read_parquet(d / "servos.parquet")
    assert srv.height == 4 * trial.steps
    elbow = srv.filter(pl.col("joint") == "elbow")["present_load"].to_numpy()
    assert np.array_equal(elbow, trial.raw[:, 9])
    p = pl.read_parquet(d / "predictions.parquet")
    assert np.array_equal(p["hand_prediction"].to_numpy(), load_predictions(pred).prediction[:, 3])
    ev = pl.read_parquet(d / "events.parquet")
    assert ev["kind"][0] == "trial_start"
    # existing tables are not overwritten without --force
    r = CliRunner().invoke(main, ["export", str(short_trial), "--parquet", str(out)])
    assert r.exit_code == 1 and "--force" in r.output


def test_export_bad_input(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"nope")
    r = CliRunner().invoke(main, ["export", str(p), "--parquet", str(tmp_path / "o")])
    assert r.exit_code == 1 and "not an MCAP file" in r.output


@pytest.mark.parametrize("table", ["signals", "servos", "emg", "control", "events"])
def test_every_table_names_its_source(short_trial, tmp_path, table):
    from dynswitch.analysis.export import export

    export([short_trial], tmp_path)
    meta = pl.read_parquet_metadata(tmp_path / short_trial.stem / f"{table}.parquet")
    assert meta["source"] == short_trial.name
