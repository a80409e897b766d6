import hashlib
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from dynswitch.capture.config import RecordConfig
from dynswitch.capture.recorder import Recorder
from dynswitch.capture.session import record_sim_trial
from dynswitch.replay.scan import scan
from dynswitch.schemas import catalogue, topics
from dynswitch.schemas.errors import RecordingError


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    record_sim_trial(RecordConfig(seed=5, duration_s=8.0), a)
    record_sim_trial(RecordConfig(seed=5, duration_s=8.0), b)
    record_sim_trial(RecordConfig(seed=6, duration_s=8.0), c)
    assert _digest(a) == _digest(b)
    assert _digest(a) != _digest(c)


def test_mcap_protobuf_decoder_reads_every_topic(short_trial):
    seen = {}
    with open(short_trial, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == topics.SIGNALS and seen[channel.topic] == 1:
                for name in catalogue.SIGNAL_NAMES:
                    assert hasattr(decoded.raw, name) and hasattr(decoded.normalised, name)
            assert schema.name == topics.MESSAGE_TYPES[channel.topic].DESCRIPTOR.full_name
    assert set(seen) == set(topics.RIG_TOPICS)
    n = seen[topics.SIGNALS]
    assert n == 2000  # 40 s at 50 Hz
    assert seen[topics.SERVOS] == seen[topics.EMG] == seen[topics.CONTROL] == n


def test_file_is_chunked_about_once_per_second_with_crcs_and_summary(short_trial):
    res = scan(short_trial)
    assert res.complete and not res.damaged
    assert 39 <= res.chunks <= 41  # 40 s of rig time
    with open(short_trial, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == res.chunks
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    # a chunk covers at most one second of log time
    assert all(ci.message_end_time - ci.message_start_time < 1e9 for ci in summary.chunk_indexes)


def test_metadata_says_what_produced_the_file(short_trial):
    res = scan(short_trial)
    meta = res.metadata["dynswitch"]
    assert meta["seed"] == "3" and meta["trial"] == "1" and meta["rig"] == "sim"
    assert meta["switching_order"] == "elbow,wrist,hand,shoulder"
    assert meta["schema_version"] == str(topics.SCHEMA_VERSION)
    config = json.loads(res.metadata["config"]["json"])
    assert config["seed"] == 3 and config["control"]["threshold_v"] > 0
    assert "description" in res.metadata["rig"]


def test_recorder_refuses_to_overwrite_without_force(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="--force"):
        Recorder(p, {})
    assert p.read_bytes() == b"precious"
    r = Recorder(p, {}, force=True)
    r.finish()
    assert p.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_message_index_records_are_laid_out_as_the_mcap_library_writes_them():
    from mcap.data_stream import RecordBuilder
    from mcap.records import MessageIndex

    from dynswitch.capture.mcap_writer import _message_index

    entries = [(1_341_100_800_000_000_000 + 20_000_000 * k, 97 * k) for k in range(50)]
    b = RecordBuilder()
    MessageIndex(channel_id=3, records=entries).write(b)
    flat = [v for pair in entries for v in pair]
    assert _message_index(3, flat) == b.end()


def test_chunk_records_are_laid_out_as_the_mcap_library_writes_them():
    import zlib

    import zstandard
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk

    from dynswitch.capture.mcap_writer import _chunk_head

    rng = np.random.default_rng(4)
    for size in (0, 1, 1000, 70_000):
        raw = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        packed = zstandard.ZstdCompressor(level=1).compress(raw)
        t0, t1 = 1_341_100_800_000_000_000 + size, 1_341_100_801_000_000_000 + 7 * size
        b = RecordBuilder()
        Chunk(
            message_start_time=t0,
            message_end_time=t1,
            uncompressed_size=len(raw),
            uncompressed_crc=zlib.crc32(raw),
            compression="zstd",
            data=packed,
        ).write(b)
        assert _chunk_head(t0, t1, raw, len(packed)) + packed == b.end()
