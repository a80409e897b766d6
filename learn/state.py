"""Learner state files: the whole lazy learner in one .npz, exact to the bit.

A file holds, besides its format version and the configuration as JSON, everything the
learner needs to continue as if it had never stopped: the lazy bookkeeping of
:mod:`dynswitch.learn.lazy` (nothing is settled, so rounding is unchanged), the previous
active indices, the predictions and the step count. Only touched feature rows are stored,
so a file is small even for the paper's 1,306,369 features.

Keys (G GVFs, n_active active features, k stored rows, m closed epochs):
    format_version  () int64            FORMAT_VERSION
    config_json     () str              LearnerConfig.to_json()
    touched         (k,) int64          stored feature indices, increasing
    rows            (k, 2G + 4) float64 their table rows [W, Zs, ehat, epoch, 2 stamps]
    hist_z          (m, G) float64      final accumulator of each closed epoch
    hist_d          (m,) float64        final scale of each closed epoch
    frame           (G + 1,) float64    scale and accumulator of the current epoch
    counters        (4,) int64          current epoch (= m), steps in it, has x, steps seen
    x               (n_active,) int64   previous active indices
    p               (G,) float64        current predictions
    v_old           (G,) float64        true online TD(lambda): v' of the previous step
"""

from __future__ import annotations

import json
import zipfile
from os import PathLike

import numpy as np

from dynswitch.learn import lazy
from dynswitch.learn.config import LearnerConfig
from dynswitch.learn.errors import LearnError

FORMAT_VERSION = 1


def write_state(
    path: str | PathLike[str], config: LearnerConfig, state: dict[str, np.ndarray]
) -> None:
    """Write ``state`` (the arrays of a Horde) and ``config`` to ``path`` exactly as named."""
    table = state["table"]
    touched = np.flatnonzero(np.any(table != 0.0, axis=1))
    m = int(state["counters"][lazy.EPOCH])
    arrays = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "config_json": np.array(config.to_json()),
        "touched": touched.astype(np.int64),
        "rows": table[touched],
        "hist_z": state["hist_z"][:m],
        "hist_d": state["hist_d"][:m],
        "frame": state["frame"],
        "counters": state["counters"],
        "x": state["x"],
        "p": state["p"],
        "v_old": state["v_old"],
    }
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _expected(config: LearnerConfig, k: int, m: int) -> dict[str, tuple[tuple[int, ...], str]]:
    g = config.n_gvfs
    return {
        "format_version": ((), "int64"),
        "touched": ((k,), "int64"),
        "rows": ((k, 2 * g + 4), "float64"),
        "hist_z": ((m, g), "float64"),
        "hist_d": ((m,), "float64"),
        "frame": ((g + 1,), "float64"),
        "counters": ((lazy.N_COUNTERS,), "int64"),
        "x": ((config.tiles.n_active,), "int64"),
        "p": ((g,), "float64"),
        "v_old": ((g,), "float64"),
    }


def read_state(
    path: str | PathLike[str], config: LearnerConfig | None = None
) -> tuple[LearnerConfig, dict[str, np.ndarray]]:
    """Read and check a state file; return its configuration and arrays.

    Args:
        path: a file written by :func:`write_state`.
        config: if given, the file's configuration must equal it.

    Raises:
        LearnError: unreadable file, other format version or configuration, missing keys,
            wrong shapes, dtypes or values.
    """
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as exc:
        raise LearnError(f"cannot read learner state {path}: {exc.strerror}") from exc
    if magic != b"PK\x03\x04":
        # np.load would take other bytes for a pickle; a state file is always an .npz archive
        raise LearnError(f"{path} is not a learner state file (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise LearnError(f"cannot read learner state {path}: {exc}") from exc
    for key in ("format_version", "config_json", "touched", "hist_d"):
        if key not in arrays:
            raise LearnError(f"{path} is not a learner state file (no {key!r})")
    if arrays["format_version"].shape != () or int(arrays["format_version"]) != FORMAT_VERSION:
        raise LearnError(
            f"{path} has state format {arrays['format_version']!s}, expected {FORMAT_VERSION}"
        )
    text = arrays.pop("config_json")
    if text.shape != () or text.dtype.kind != "U":
        raise LearnError(f"{path} has a malformed configuration")
    try:
        saved = LearnerConfig.from_json(str(text))
    except (LearnError, TypeError) as exc:
        raise LearnError(f"{path} has an invalid configuration: {exc}") from exc
    if config is not None and saved != config:
        raise LearnError(f"{path} was saved with another configuration: {saved.to_json()}")
    k, m = arrays["touched"].shape[0], arrays["hist_d"].shape[0]
    expected = _expected(saved, k, m)
    for key in sorted(set(arrays) ^ set(expected)):
        what = "unexpected" if key in arrays else "missing"
        raise LearnError(f"{path}: {what} array {key!r}")
    for key, (shape, dtype) in expected.items():
        a = arrays[key]
        if a.shape != shape or a.dtype != np.dtype(dtype):
            raise LearnError(f"{path}: {key!r} is {a.dtype} {a.shape}, expected {dtype} {shape}")
    n = saved.tiles.n_features
    touched = arrays["touched"]
    if k and (touched[0] < 0 or touched[-1] >= n or np.any(np.diff(touched) <= 0)):
        raise LearnError(f"{path}: feature rows are not increasing indices below {n}")
    x = arrays["x"]
    if x.size and (x.min() < 0 or x.max() >= n):
        raise LearnError(f"{path}: previous features outside [0, {n})")
    counters = arrays["counters"]
    if counters[lazy.EPOCH] != m or np.any(counters < 0) or counters[lazy.HAS_X] > 1:
        raise LearnError(f"{path}: inconsistent counters {counters.tolist()}")
    epochs = arrays["rows"][:, 2 * saved.n_gvfs + 1]
    if k and (epochs.min() < 0 or epochs.max() > m or np.any(epochs != np.floor(epochs))):
        raise LearnError(f"{path}: feature epochs outside [0, {m}]")
    for key in ("rows", "hist_z", "hist_d", "frame", "p", "v_old"):
        if not np.isfinite(arrays[key]).all():
            raise LearnError(f"{path}: {key!r} holds non-finite values")
    return saved, arrays


def describe(path: str | PathLike[str]) -> dict:
    """The configuration (as a dict) and step count of a state file, for reports."""
    saved, arrays = read_state(path)
    return {
        "format_version": FORMAT_VERSION,
        "config": json.loads(saved.to_json()),
        "n_steps": int(arrays["counters"][lazy.N_STEPS]),
    }
