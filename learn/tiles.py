"""Tile coding: a pure function from a normalised observation to active feature indices.

The tile coder holds nothing but its configuration (and arrays derived from it). Each *array*
is a grid over a few observation columns; each array has ``n_tilings`` copies (*tilings*) of
the grid, shifted from the origin by random offsets; every tiling has ``n_bins`` tiles per
axis. Exactly one tile per tiling is active, plus an optional always-active bias feature.

Offsets. ``np.random.default_rng(seed).uniform(0, 1, size=(n_arrays, n_tilings, max_dims))``
gives ``offsets[k, t, a]``, the shift of axis ``a`` of tiling ``t`` of array ``k`` in units
of one tile width (``max_dims`` is the largest number of columns of any array; arrays with
fewer columns ignore the extra draws). Along one axis, a value ``v`` clipped to [0, 1] falls
in tile ``floor(v * n_bins + offset)``, clipped to ``[0, n_bins - 1]``. The tiling's tile
boundaries therefore sit at ``(i - offset) / n_bins``; the last tile is up to one tile
width wider than the others, so 1.0 lands in a valid tile and each axis keeps exactly
``n_bins`` tiles (the paper's ``6 ** 5`` tiles per tiling of a 5-axis array).

Index layout. Array ``k`` owns a contiguous block of ``n_tilings * n_bins ** d_k`` indices
starting at ``bases[k]`` (the blocks follow the order of ``arrays``). Inside it, tiling
``t`` owns the sub-block starting at ``bases[k] + t * n_bins ** d_k``, and the tile with
per-axis tile numbers ``(c_0, ..., c_{d-1})`` is at ``sum_a c_a * n_bins ** a`` within it
(axis 0, the array's first column, varies fastest). The bias feature, when present, is the
last index, ``n_features - 1``. Active indices come out array by array, tiling by tiling,
then the bias: ``out[k * n_tilings + t]``. They are distinct within a step by construction.
"""

# Compiled with numba's cache=True. The cache of a kernel holds the code of the kernels it
# calls from other modules and is not invalidated when only those change: after editing any
# kernel module of this package, delete the package's __pycache__ directory.

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numba
import numpy as np

from dynswitch.learn.errors import LearnError

N_SIGNALS = 32
"""Length of a rig observation: 4 positions, 16 per-servo signals, 4 sensors, 8 per-joint."""

POSITION_COLUMNS = (0, 1, 2, 3)
"""Servo positions (shoulder, elbow, wrist, hand): the first four axes of every paper array."""


def _paper_arrays() -> tuple[tuple[int, ...], ...]:
    return tuple((*POSITION_COLUMNS, column) for column in range(4, N_SIGNALS))


@dataclass(frozen=True)
class TileCoderConfig:
    """Configuration of a tile coder; the defaults are the paper's.

    Attributes:
        n_bins: tiles per axis of every tiling.
        n_tilings: tilings per array.
        arrays: for each array, the observation columns it spans (distinct, in axis order).
            Default: the paper's 28 arrays ``(0, 1, 2, 3, 4 + k)`` for ``k`` in 0..27.
        bias: add one always-active feature.
        seed: seed of ``np.random.default_rng`` drawing the tiling offsets.
        n_inputs: length of one observation vector (32 for the rig).
    """

    n_bins: int = 6
    n_tilings: int = 6
    arrays: tuple[tuple[int, ...], ...] = field(default_factory=_paper_arrays)
    bias: bool = True
    seed: int = 0
    n_inputs: int = N_SIGNALS

    def __post_init__(self) -> None:
        arrays = tuple(tuple(int(c) for c in array) for array in self.arrays)
        object.__setattr__(self, "arrays", arrays)
        for name in ("n_bins", "n_tilings", "seed", "n_inputs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise LearnError(f"tile coder {name} must be an integer, got {value!r}")
        if self.n_bins < 1 or self.n_tilings < 1 or self.n_inputs < 1:
            raise LearnError("tile coder n_bins, n_tilings and n_inputs must be at least 1")
        if not isinstance(self.bias, bool):
            raise LearnError(f"tile coder bias must be a bool, got {self.bias!r}")
        if not arrays and not self.bias:
            raise LearnError("tile coder needs at least one array or the bias feature")
        for array in arrays:
            if not array:
                raise LearnError("tile coder arrays must each span at least one column")
            if len(set(array)) != len(array):
                raise LearnError(f"tile coder array {array} repeats a column")
            if min(array) < 0 or max(array) >= self.n_inputs:
                raise LearnError(
                    f"tile coder array {array} has a column outside 0..{self.n_inputs - 1}"
                )
        if self.n_features >= 2**53:
            raise LearnError(f"tile coder has too many features ({self.n_features})")

    @classmethod
    def paper(cls) -> TileCoderConfig:
        """The paper's coder: 28 five-axis arrays, 6 bins, 6 tilings, bias (1,306,369)."""
        return cls()

    @property
    def n_features(self) -> int:
        """Total number of binary features."""
        return sum(self.n_tilings * self.n_bins ** len(a) for a in self.arrays) + int(self.bias)

    @property
    def n_active(self) -> int:
        """Number of features active at every step."""
        return len(self.arrays) * self.n_tilings + int(self.bias)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary (arrays as lists of lists)."""
        d = asdict(self)
        d["arrays"] = [list(a) for a in self.arrays]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TileCoderConfig:
        """Inverse of :meth:`to_dict`; raises LearnError on unknown or malformed fields."""
        if not isinstance(d, dict):
            raise LearnError("tile coder configuration must be a JSON object")
        known = {"n_bins", "n_tilings", "arrays", "bias", "seed", "n_inputs"}
        unknown = set(d) - known
        if unknown:
            raise LearnError(f"unknown tile coder configuration fields: {sorted(unknown)}")
        kwargs = dict(d)
        if "arrays" in kwargs:
            try:
                kwargs["arrays"] = tuple(tuple(a) for a in kwargs["arrays"])
            except TypeError as exc:
                raise LearnError("tile coder arrays must be a list of lists") from exc
        return cls(**kwargs)

    def to_json(self) -> str:
        """JSON text of :meth:`to_dict`, with sorted keys."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> TileCoderConfig:
        """Inverse of :meth:`to_json`."""
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LearnError(f"tile coder configuration is not valid JSON: {exc}") from exc
        return cls.from_dict(d)


LANES = 8
"""The tilings of an array are computed together, padded to a multiple of this (one vector)."""


@numba.njit(cache=True, inline="always")
def _encode_rows(S, out, columns, dims, lane_offsets, lane_bases, axis_strides, used, n_bins,
                 bias_index, n_axes):  # fmt: skip
    n_arrays = dims.shape[0]
    n_lanes = lane_offsets.shape[2]
    n_tilings = (out.shape[1] - (1 if bias_index >= 0 else 0)) // max(n_arrays, 1)
    top = float(n_bins - 1)
    scaled = np.zeros(S.shape[1])
    values = np.empty(n_axes)
    lanes = np.empty(n_lanes, dtype=np.int64)
    for t in range(S.shape[0]):
        for n in range(used.shape[0]):
            v = S[t, used[n]]
            if np.isnan(v):
                return t
            scaled[used[n]] = min(max(v, 0.0), 1.0) * n_bins
        j = 0
        for k in range(n_arrays):
            for a in range(n_axes):
                values[a] = scaled[columns[k, a]]
            # every tiling of the array at once: the lane loop vectorises
            for lane in range(n_lanes):
                # tile numbers and their weighted sum in float64 (exact below 2**53, and
                # faster than 64-bit integer multiplies)
                within = 0.0
                for a in range(n_axes):
                    c = np.floor(values[a] + lane_offsets[k, a, lane])
                    within += min(c, top) * axis_strides[k, a]
                lanes[lane] = lane_bases[k, lane] + int(within)
            for tiling in range(n_tilings):
                out[t, j + tiling] = lanes[tiling]
            j += n_tilings
        if bias_index >= 0:
            out[t, j] = bias_index
    return -1


@numba.njit(cache=True, nogil=True)
def encode_rows(S, out, columns, dims, lane_offsets, lane_bases, axis_strides, used, n_bins,
                bias_index):  # fmt: skip
    """Write the active indices of each row of ``S`` into ``out``; -1, or the first NaN row.

    ``S`` (T, n_inputs) float64; ``out`` (T, n_active) int64; ``columns`` (n_arrays,
    max_dims) int64, the columns of each array (unused axes repeat a used column);
    ``dims`` (n_arrays,) int64; ``lane_offsets`` (n_arrays, max_dims, n_lanes) float64,
    tiling offsets in tile widths, tilings last and padded with zeros to ``n_lanes``;
    ``lane_bases`` (n_arrays, n_lanes) int64, first index of each tiling; ``axis_strides``
    (n_arrays, max_dims) float64, ``n_bins ** axis`` and 0 for unused axes; ``used`` int64 the
    columns read; ``bias_index`` -1 for no bias. Rows from the returned one on are left
    unspecified.
    """
    n_axes = columns.shape[1]
    # a constant number of axes for the paper's arrays (the axis loop unrolls)
    if n_axes == 5:
        return _encode_rows(S, out, columns, dims, lane_offsets, lane_bases, axis_strides,
                            used, n_bins, bias_index, 5)  # fmt: skip
    return _encode_rows(S, out, columns, dims, lane_offsets, lane_bases, axis_strides, used,
                        n_bins, bias_index, n_axes)  # fmt: skip


class TileCoder:
    """Tile coder for a :class:`TileCoderConfig` (see the module docstring for the layout).

    Attributes:
        config: the configuration.
        n_features: total number of binary features.
        n_active: number of active features per observation.
        offsets: (n_arrays, n_tilings, max_dims) float64 tiling offsets in tile widths.
        bases: (n_arrays,) int64 first index of each array's block.
    """

    def __init__(self, config: TileCoderConfig | None = None) -> None:
        self.config = config if config is not None else TileCoderConfig()
        cfg = self.config
        self.n_features = cfg.n_features
        self.n_active = cfg.n_active
        n_arrays = len(cfg.arrays)
        max_dims = max((len(a) for a in cfg.arrays), default=1)
        self.columns = np.zeros((n_arrays, max_dims), dtype=np.int64)
        self.dims = np.zeros(n_arrays, dtype=np.int64)
        self.bases = np.zeros(n_arrays, dtype=np.int64)
        base = 0
        for k, array in enumerate(cfg.arrays):
            self.columns[k, : len(array)] = array
            self.dims[k] = len(array)
            self.bases[k] = base
            base += cfg.n_tilings * cfg.n_bins ** len(array)
        rng = np.random.default_rng(cfg.seed)
        self.offsets = rng.uniform(0.0, 1.0, size=(n_arrays, cfg.n_tilings, max_dims))
        self.bias_index = base if cfg.bias else -1
        sizes = cfg.n_bins**self.dims
        self.tile_bases = self.bases[:, None] + np.arange(cfg.n_tilings)[None, :] * sizes[:, None]
        self.strides = cfg.n_bins ** np.arange(max_dims, dtype=np.int64)
        self.used_columns = np.unique(
            np.concatenate([np.array(a, dtype=np.int64) for a in cfg.arrays] or [[0]])
        ).astype(np.int64)
        # the kernel's layout: tilings last, padded to whole vectors; unused axes count 0
        n_lanes = -(-cfg.n_tilings // LANES) * LANES
        self._lane_offsets = np.zeros((n_arrays, max_dims, n_lanes))
        self._lane_offsets[:, :, : cfg.n_tilings] = self.offsets.transpose(0, 2, 1)
        self._lane_bases = np.zeros((n_arrays, n_lanes), dtype=np.int64)
        self._lane_bases[:, : cfg.n_tilings] = self.tile_bases
        self._axis_strides = np.zeros((n_arrays, max_dims))  # float64, see encode_rows
        self._columns = self.columns.copy()
        for k, array in enumerate(cfg.arrays):
            self._axis_strides[k, : len(array)] = self.strides[: len(array)]
            self._lane_offsets[k, len(array) :] = 0.0
            self._columns[k, len(array) :] = array[0]
        for a in (
            self.columns, self.dims, self.bases, self.offsets, self.tile_bases, self.strides,
            self.used_columns, self._lane_offsets, self._lane_bases, self._axis_strides,
            self._columns,
        ):  # fmt: skip
            a.setflags(write=False)

    def kernel_args(self) -> tuple:
        """The arrays and scalars :func:`encode_rows` takes after ``S`` and ``out``."""
        return (
            self._columns,
            self.dims,
            self._lane_offsets,
            self._lane_bases,
            self._axis_strides,
            self.used_columns,
            self.config.n_bins,
            self.bias_index,
        )

    def check_observation(self, s: np.ndarray) -> np.ndarray:
        """``s`` as a contiguous float64 (n_inputs,) array, or raise LearnError."""
        s = np.ascontiguousarray(s, dtype=np.float64)
        if s.shape != (self.config.n_inputs,):
            raise LearnError(
                f"observation must have shape ({self.config.n_inputs},), got {s.shape}"
            )
        return s

    def encode(self, s: np.ndarray) -> np.ndarray:
        """Active indices of one observation.

        Args:
            s: (n_inputs,) observation, normalised to [0, 1] (values outside are clipped).

        Returns:
            (n_active,) int64 distinct feature indices, in the order of the module docstring.

        Raises:
            LearnError: wrong shape, or NaN in a column the coder reads.
        """
        s = self.check_observation(s)
        out = np.empty((1, self.n_active), dtype=np.int64)
        if encode_rows(s[None, :], out, *self.kernel_args()) >= 0:
            raise LearnError("observation holds NaN in a tile-coded column")
        return out[0]

    def check_batch(self, S: np.ndarray) -> np.ndarray:
        """``S`` as a contiguous float64 (T, n_inputs) array free of NaN where it is coded.

        Raises:
            LearnError: wrong shape, or NaN in a column the coder reads (names the row).
        """
        S = np.ascontiguousarray(S, dtype=np.float64)
        if S.ndim != 2 or S.shape[1] != self.config.n_inputs:
            raise LearnError(
                f"observations must have shape (T, {self.config.n_inputs}), got {S.shape}"
            )
        bad = np.isnan(S[:, self.used_columns]).any(axis=1)
        if bad.any():
            raise LearnError(f"observation {int(np.argmax(bad))} holds NaN in a tile-coded column")
        return S

    def encode_batch(self, S: np.ndarray) -> np.ndarray:
        """Active indices of every observation of a trial.

        Args:
            S: (T, n_inputs) observations, normalised to [0, 1].

        Returns:
            (T, n_active) int64; row ``t`` equals ``encode(S[t])``.

        Raises:
            LearnError: wrong shape, or NaN in a column the coder reads (names the row).
        """
        S = self.check_batch(S)
        out = np.empty((S.shape[0], self.n_active), dtype=np.int64)
        encode_rows(S, out, *self.kernel_args())  # releases the GIL
        return out
