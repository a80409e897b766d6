"""Which recording a predictions file belongs to, by content.

A predictions file from `dynswitch replay` records the SHA-256 of every recording it was made
from (its ``sources`` metadata); a recording made with a learner on the rig holds its own
/learn/predictions. Predictions are matched to a recording by that content, never by name
or log time alone: trials of different sessions share names and log times.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..inputs import open_regular
from ..outputs import same_file
from ..replay.recording import PredictionTrack
from ..schemas.errors import ReadError


def sha256(path: str | Path, what: str = "a recording") -> str:
    """The SHA-256 of regular file ``path``'s bytes (``what`` it is meant to be, for the
    refusal of anything else), as hex.

    Opened as every input is (:func:`inputs.open_regular`): a FIFO or a device is refused in
    one line instead of blocking or streaming for ever; the bytes hashed are the file's at
    the open (a file that grows meanwhile is hashed to that size)."""
    h = hashlib.sha256()
    with open_regular(path, what) as (f, size):
        left = size
        while left > 0:
            block = f.read(min(1 << 20, left))
            if not block:
                break
            h.update(block)
            left -= len(block)
    return h.hexdigest()


def made_from(track: PredictionTrack) -> list[str]:
    """The SHA-256 of every recording ``track`` was made from."""
    text = track.metadata.get("sources", {}).get("json")
    if text:
        return [str(s.get("sha256")) for s in json.loads(text)]
    return [sha256(track.path)]  # predictions recorded on the rig, inside the recording


def check_predictions_for(recording: str | Path, track: PredictionTrack) -> None:
    """Refuse ``track`` unless it was made from ``recording`` (by content), naming both
    files in full."""
    if same_file(recording, track.path):
        return
    if sha256(recording) in made_from(track):
        return
    text = track.metadata.get("sources", {}).get("json")
    if text:
        names = ", ".join(str(s.get("path") or s.get("name", "?")) for s in json.loads(text))
    else:
        names = f"the recording it is part of ({os.path.abspath(track.path)})"
    raise ReadError(
        f"{os.path.abspath(track.path)} holds predictions for {names}, "
        f"not for {os.path.abspath(recording)}"
    )
