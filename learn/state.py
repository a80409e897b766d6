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
    counters        (5,) int64          current epoch (= m), steps in it, has x, steps seen,
                                        resident mode
    x               (n_active,) int64   previous active indices
    p               (G,) float64        current predictions
    v_old           (G,) float64        true online TD(lambda): v' of the previous step
    base            (n_active, G) f8    resident features (resident.py): bases,
    acc             (G,) float64        the sum of updates since the last rebase,
    entry           (n_active,) f8      the traces they became resident with,
    since           (n_active,) int64   and the step counts then

In resident mode the rows of the features of x hold the marker ``-1 - n`` as their epoch.
Format 1 (before resident features) had 4 counters and none of the last four arrays; it is
read as a learner in the table's mode.
"""

from __future__ import annotations

import json
import zipfile
from os import PathLike

import numpy as np

from dynswitch.learn import lazy, resident
from dynswitch.learn.config import LearnerConfig
from dynswitch.learn.errors import LearnError

FORMAT_VERSION = 2
RESIDENT_KEYS = ("base", "acc", "entry", "since")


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
        **{key: state[key] for key in RESIDENT_KEYS},
    }
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _expected(
    config: LearnerConfig, k: int, m: int, version: int
) -> dict[str, tuple[tuple[int, ...], str]]:
    g, n_active = config.n_gvfs, config.tiles.n_active
    if version == 1:
        expected = _expected(config, k, m, 2)
        expected["counters"] = ((lazy.N_COUNTERS - 1,), "int64")
        for key in RESIDENT_KEYS:
            del expected[key]
        return expected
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
        "base": ((n_active, g), "float64"),
        "acc": ((g,), "float64"),
        "entry": ((n_active,), "float64"),
        "since": ((n_active,), "int64"),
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
    version = arrays["format_version"]
    if version.shape != () or int(version) not in (1, FORMAT_VERSION):
        raise LearnError(f"{path} has state format {version!s}, expected {FORMAT_VERSION} (or 1)")
    version = int(version)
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
    expected = _expected(saved, k, m, version)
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
    if version == 1:
        arrays["counters"] = np.append(arrays["counters"], 0)
        arrays.update(resident.new_arrays(saved.tiles.n_active, saved.n_gvfs))
    counters = arrays["counters"]
    can_hold = saved.algorithm == "td_lambda" and saved.trace == "replacing"
    if (
        counters[lazy.EPOCH] != m
        or np.any(counters < 0)
        or counters[lazy.HAS_X] > 1
        or counters[lazy.RESIDENT] > (counters[lazy.HAS_X] if can_hold else 0)
    ):
        raise LearnError(f"{path}: inconsistent counters {counters.tolist()}")
    epochs = arrays["rows"][:, 2 * saved.n_gvfs + 1]
    held = epochs < 0
    if k and (epochs.max() > m or np.any(epochs != np.floor(epochs))):
        raise LearnError(f"{path}: feature epochs outside [0, {m}]")
    # resident mode: exactly the rows of x carry markers, -1 - (their position)
    markers = np.full(x.shape[0], np.nan)
    if counters[lazy.RESIDENT] and k:
        at = np.searchsorted(touched, x)
        if np.all(at < k) and np.array_equal(touched[np.minimum(at, k - 1)], x):
            markers = epochs[at]
    expected_markers = -1.0 - np.arange(x.shape[0])
    if (counters[lazy.RESIDENT] and not np.array_equal(markers, expected_markers)) or (
        held.sum() != (x.shape[0] if counters[lazy.RESIDENT] else 0)
    ):
        raise LearnError(f"{path}: resident features do not match the previous features")
    if np.any(arrays["since"] > counters[lazy.N_STEPS]):
        raise LearnError(f"{path}: resident features from the future")
    for key in ("rows", "hist_z", "hist_d", "frame", "p", "v_old", "base", "acc", "entry"):
        if not np.isfinite(arrays[key]).all():
            raise LearnError(f"{path}: {key!r} holds non-finite values")
    return saved, arrays


def describe(path: str | PathLike[str]) -> dict:
    """The configuration (as a dict) and step count of a state file, for reports."""
    saved, arrays = read_state(path)
    return {
        "format_version": int(arrays["format_version"]),
        "config": json.loads(saved.to_json()),
        "n_steps": int(arrays["counters"][lazy.N_STEPS]),
    }
