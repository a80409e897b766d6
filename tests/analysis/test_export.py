import json

import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner

from dynswitch.cli import main
from dynswitch.replay.recording import load, load_predictions


def test_export_tables_hold_the_recording_with_units(short_trial, tmp_path):
    from dynswitch.analysis.experiments.replay import replay_predictions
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
    assert np.all(np.diff(emg["log_time"].cast(pl.Int64).to_numpy()) == 500_000)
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


def test_tables_read_back_typed_with_units_through_pyarrow_and_polars(short_trial, tmp_path):
    """Every table, read with pyarrow and with polars: log times as Datetime("ns", "UTC"),
    times since the trial's start as Duration, joints as Enum, each column's unit in its
    Arrow field metadata and all of them in the file's metadata."""
    pq = pytest.importorskip("pyarrow.parquet")
    pa = pytest.importorskip("pyarrow")
    from dynswitch.analysis.experiments.replay import replay_predictions
    from dynswitch.analysis.export import TABLES, export
    from dynswitch.learn import LearnerConfig, TileCoderConfig
    from dynswitch.schemas.catalogue import JOINTS

    pred = tmp_path / "pred.mcap"
    replay_predictions(
        [short_trial], pred, LearnerConfig(tiles=TileCoderConfig(n_bins=4, n_tilings=2))
    )
    export([short_trial], tmp_path / "pq", predictions=pred)
    trial = load(short_trial)
    t0 = int(trial.log_time_ns[0])
    joint = pl.Enum(list(JOINTS))
    for table in TABLES:
        f = tmp_path / "pq" / short_trial.stem / f"{table}.parquet"
        arrow = pq.read_table(f)
        schema = arrow.schema
        df = pl.read_parquet(f)
        assert df.height == arrow.num_rows > 0
        # types
        assert df.schema["log_time"] == pl.Datetime("ns", "UTC")
        assert df.schema["time"] == pl.Duration("ns")
        assert schema.field("log_time").type == pa.timestamp("ns", tz="UTC")
        assert schema.field("time").type == pa.duration("ns")
        ns = df["log_time"].cast(pl.Int64).to_numpy()
        assert np.array_equal(df["time"].cast(pl.Int64).to_numpy(), ns - t0)
        assert np.array_equal(arrow.column("log_time").cast(pa.int64()).to_numpy(), ns)
        for name, dtype in df.schema.items():
            if name in ("joint", "selected_joint"):
                assert dtype == joint, (table, name)
                assert pa.types.is_dictionary(schema.field(name).type)
            if name == "switching_order":
                assert dtype == pl.List(joint), (table, name)
        # units: per field in pyarrow, all of them in the file's metadata for polars
        units = json.loads(pl.read_parquet_metadata(f)["units"])
        assert json.loads(schema.metadata[b"units"]) == units
        assert schema.metadata[b"source"] == short_trial.name.encode()
        for field in schema:
            assert field.metadata and b"unit" in field.metadata, (table, field.name)
            assert field.metadata[b"unit"].decode() == units[field.name]
        assert set(units) == set(df.columns)
    d = tmp_path / "pq" / short_trial.stem
    ctl = pl.read_parquet(d / "control.parquet")
    want = [JOINTS[j] if j >= 0 else None for j in trial.selected]
    assert ctl["selected_joint"].to_list() == want
    assert ctl["switching_order"][0].to_list() == [JOINTS[j] for j in trial.order_in_force[0]]
    assert np.array_equal(ctl["log_time"].cast(pl.Int64).to_numpy(), trial.log_time_ns)
    srv = pl.read_parquet(d / "servos.parquet")
    assert srv["joint"].head(4).to_list() == list(JOINTS)
    units = json.loads(pl.read_parquet_metadata(d / "signals.parquet")["units"])
    assert units["hand_force"] == "V"
    field = pq.read_table(d / "signals.parquet").schema.field("hand_force")
    assert field.metadata[b"unit"] == b"V"


def test_export_reports_its_progress_on_stderr_only(short_trial, tmp_path):
    import shutil

    files = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    for f in files:
        shutil.copyfile(short_trial, f)
    r = CliRunner().invoke(main, ["export", *map(str, files), "--parquet", str(tmp_path / "pq")])
    assert r.exit_code == 0, r.output
    assert [line for line in r.stderr.splitlines() if line.startswith("exporting")] == [
        line
        for line in r.stderr.splitlines()
        if line.startswith("exporting: 2 of 2 recordings in ")
    ]
    assert "exporting: 2 of 2 recordings in " in r.stderr
    assert "exporting" not in r.stdout
    assert [line.split(":")[0] for line in r.stdout.splitlines()] == ["a.mcap", "b.mcap"]
