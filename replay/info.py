"""What a recording holds, for `dynswitch info`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..schemas import topics
from .recording import parse_messages, validate
from .scan import scan


def _rate_hz(log_times: list[int]) -> float | None:
    """Messages per second from the median interval (robust to the gap between trials)."""
    if len(log_times) < 2:
        return None
    d = np.diff(np.sort(np.asarray(log_times, dtype=np.int64)))
    d = d[d > 0]
    return round(1e9 / float(np.median(d)), 3) if d.size else None


def describe(path: str | Path) -> dict[str, Any]:
    """A JSON-ready description of one recording (see README, `dynswitch info --json`)."""
    res = scan(path)
    by_topic = validate(res, required=())
    times: dict[int, list[int]] = {}
    for m in res.messages:
        times.setdefault(m.channel_id, []).append(m.log_time)
    counts = {c: len(t) for c, t in times.items()}
    first = {c: min(t) for c, t in times.items()}
    topic_info: dict[str, Any] = {}
    for cid, ch in sorted(res.channels.items(), key=lambda kv: kv[1].topic):
        n = counts.get(cid, 0)
        schema = res.schemas.get(ch.schema_id)
        topic_info[ch.topic] = {
            "messages": n,
            "schema": schema.name if schema is not None else "",
            "encoding": ch.message_encoding,
            "rate_hz": _rate_hz(times.get(cid, [])),
        }
    # a rig recording counts its steps in /rig/signals, a predictions file in its predictions
    step_topic = topics.SIGNALS if topics.SIGNALS in by_topic else topics.PREDICTIONS
    sig = by_topic.get(step_topic)
    steps = counts.get(sig, 0) if sig is not None else 0
    duration = steps * topics.STEP_NS / 1e9
    emg_samples = 0
    emg_gaps = 0
    emg_gap_samples = 0
    emg_rate = None
    emg_channels: list[str] = []
    cid = by_topic.get(topics.EMG)
    if cid is not None:
        expected = None
        msgs = sorted((m for m in res.messages if m.channel_id == cid), key=lambda m: m.log_time)
        for block in parse_messages(res.path, topics.EMG, msgs):
            if emg_rate is None:
                emg_rate = block.sample_rate_hz
                emg_channels = list(block.channel_names)
            if block.gap_samples or (expected is not None and block.first_sample_index != expected):
                emg_gaps += 1
                emg_gap_samples += block.gap_samples or abs(block.first_sample_index - expected)
            emg_samples += block.samples_per_channel
            expected = block.first_sample_index + block.samples_per_channel
    meta = res.metadata.get("dynswitch", {})
    return {
        "path": str(res.path),
        "size_bytes": res.size,
        "steps": steps,
        "duration_s": round(duration, 3),
        "start_ns": min(first.values()) if first else None,
        "topics": topic_info,
        "emg_samples": emg_samples,
        "emg_gaps": emg_gaps,
        "emg_gap_samples": emg_gap_samples,
        "emg_rate_hz": emg_rate,
        "emg_channels": emg_channels,
        "chunks": res.chunks,
        "damaged": res.damaged,
        "problems": res.problems,
        "metadata": {k: v for k, v in sorted(res.metadata.items()) if k != "config"},
        "trial": meta.get("trial"),
        "seed": meta.get("seed"),
    }
