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
from collections import Counter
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


MAX_TABLE_BYTES = 1 << 30
"""The most bytes a learner's table may take: features x (2 x GVFs + 4) float64, the weights,
the traces and the lazy bookkeeping (learn/lazy.py). 1 GiB is 8.6x the paper's table (1,306,369
features x 4 GVFs: 125 MB), so the paper's layout passes with a wide margin, up to 9 bins per
axis pass; an evaluation or a sweep holds one table per worker, so a 12-bin coder (4 GB a
worker) or a 14-bin one (8.7 GB) is refused when it is configured, not by the system."""
MAX_ACTIVE = 1024
"""The most features active at a step (arrays x tilings + bias): 6x the paper's 169. A trial
is encoded whole, steps x active x 8 bytes (the paper's: 1.1 MB a minute of rig time)."""
MAX_INPUTS = 4096
"""The longest observation a coder may read (the rig's is 32 signals)."""
MAX_SEED = 2**63 - 1
"""The largest seed of the tiling offsets (seeds are int64 in every table that holds them)."""
MIN_TABLE_COLUMNS = 2 * 1 + 4
"""Table columns of a learner of a single GVF: the least any learner needs per feature."""


def table_bytes(n_features: int, n_gvfs: int) -> int:
    """Bytes of the table of a learner of ``n_features`` features and ``n_gvfs`` GVFs."""
    return n_features * (2 * n_gvfs + 4) * 8


def check_integer(key: str, value: Any, lo: int, hi: int) -> int:
    """``value`` as an int in [lo, hi], or one LearnError line naming ``key``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise LearnError(f"{key} must be an integer, got {shown(value)}")
    value = int(value)
    if not lo <= value <= hi:
        raise LearnError(f"{key} must be an integer in [{lo:,}, {hi:,}], got {shown(value)}")
    return value


def shown(value: Any) -> str:
    """A short repr of a value for a one-line message (a huge integer is not printed)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"an integer of about {int(abs(value).bit_length() * 0.30103) + 1:,} digits"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _arrays(value: Any, n_inputs: int) -> tuple[tuple[int, ...], ...]:
    """``value`` as the coder's arrays: a list of non-empty lists of distinct columns."""
    if not isinstance(value, list | tuple):
        raise LearnError(f"tiles.arrays must be a list of lists of columns, got {shown(value)}")
    if len(value) > MAX_ACTIVE:
        raise LearnError(f"tiles.arrays holds {len(value):,} arrays, more than {MAX_ACTIVE:,}")
    arrays = []
    for k, array in enumerate(value):
        key = f"tiles.arrays[{k}]"
        if not isinstance(array, list | tuple):
            raise LearnError(f"{key} must be a list of columns, got {shown(array)}")
        if not array:
            raise LearnError(f"{key} must span at least one column")
        columns = tuple(check_integer(f"{key}", c, 0, n_inputs - 1) for c in array)
        if len(set(columns)) != len(columns):
            raise LearnError(f"{key} {columns} repeats a column")
        arrays.append(columns)
    return tuple(arrays)


def _count_features(n_bins: int, n_tilings: int, arrays: tuple, cap: int) -> int:
    """Features of the coder, or ``cap + 1`` as soon as they exceed ``cap`` (so that no
    astronomical power is ever computed)."""
    total = 0
    for array in arrays:
        block = n_tilings
        for _ in array:
            block *= n_bins
            if block > cap:
                return cap + 1
        total += block
        if total > cap:
            return cap + 1
    return total


@dataclass(frozen=True)
class TileCoderConfig:
    """Configuration of a tile coder; the defaults are the paper's.

    Every field is checked here, so that a coder from JSON, a state file or a sweep gets the
    same one-line :class:`LearnError`, naming the key (``tiles.n_bins``...), for any value it
    cannot use; in particular its table must fit in :data:`MAX_TABLE_BYTES` even for one GVF
    (:class:`LearnerConfig` checks it for its number of GVFs).

    Attributes:
        n_bins: tiles per axis of every tiling (at least 1).
        n_tilings: tilings per array (at least 1).
        arrays: for each array, the observation columns it spans (distinct, in axis order).
            Default: the paper's 28 arrays ``(0, 1, 2, 3, 4 + k)`` for ``k`` in 0..27.
        bias: add one always-active feature.
        seed: seed of ``np.random.default_rng`` drawing the tiling offsets, in [0, 2**63).
        n_inputs: length of one observation vector (32 for the rig; at most
            :data:`MAX_INPUTS`).
    """

    n_bins: int = 6
    n_tilings: int = 6
    arrays: tuple[tuple[int, ...], ...] = field(default_factory=_paper_arrays)
    bias: bool = True
    seed: int = 0
    n_inputs: int = N_SIGNALS

    def __post_init__(self) -> None:
        cap = MAX_TABLE_BYTES // (MIN_TABLE_COLUMNS * 8)
        checked = {
            "n_bins": check_integer("tiles.n_bins", self.n_bins, 1, cap),
            "n_tilings": check_integer("tiles.n_tilings", self.n_tilings, 1, MAX_ACTIVE),
            "seed": check_integer("tiles.seed", self.seed, 0, MAX_SEED),
            "n_inputs": check_integer("tiles.n_inputs", self.n_inputs, 1, MAX_INPUTS),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        if not isinstance(self.bias, bool):
            raise LearnError(f"tiles.bias must be true or false, got {shown(self.bias)}")
        arrays = _arrays(self.arrays, self.n_inputs)
        object.__setattr__(self, "arrays", arrays)
        if not arrays and not self.bias:
            raise LearnError("tiles: the coder needs at least one array or the bias feature")
        if self.n_active > MAX_ACTIVE:
            raise LearnError(
                f"tiles: {len(arrays)} arrays x n_tilings {self.n_tilings} make {self.n_active:,} "
                f"active features, more than {MAX_ACTIVE:,}"
            )
        # counted exactly up to 2**64 features (a number of a few digits), beyond that capped
        n = _count_features(self.n_bins, self.n_tilings, arrays, 2**64) + int(self.bias)
        if n > cap:
            features = f"{n:,} features" if n <= 2**64 else "more than 2**64 features"
            size = f"{table_bytes(n, 1):,} bytes" if n <= 2**64 else "more"
            raise LearnError(
                f"tiles: n_bins {self.n_bins} with n_tilings {self.n_tilings} and "
                f"{len(arrays)} arrays make {features}, whose table would take {size} even "
                f"for one GVF, more than the {MAX_TABLE_BYTES:,} bytes (1 GiB) a learner may take"
            )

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
            raise LearnError(f"tiles must be a JSON object, got {shown(d)}")
        known = {"n_bins", "n_tilings", "arrays", "bias", "seed", "n_inputs"}
        unknown = set(d) - known
        if unknown:
            names = [f"tiles.{k}" for k in sorted(map(str, unknown))]  # quoted, escaped
            raise LearnError(f"unknown tile coder configuration fields: {names}")
        return cls(**d)

    def to_json(self) -> str:
        """JSON text of :meth:`to_dict`, with sorted keys."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> TileCoderConfig:
        """Inverse of :meth:`to_json`."""
        return cls.from_dict(loads(text, "tile coder configuration"))


def loads(text: str, what: str) -> Any:
    """The JSON value of ``text``, strictly: one LearnError line (naming ``what``) for text
    that is not JSON, nests too deeply for the parser, repeats a key, or holds an integer too
    long to convert."""
    if not isinstance(text, str):
        raise LearnError(f"{what} must be JSON text, got {type(text).__name__}")
    try:
        # NaN and Infinity are parsed, and refused by the field that holds them, by name
        return json.loads(text, object_pairs_hook=_unique_keys)
    except LearnError as e:
        raise LearnError(f"{what}: {e}") from None
    except RecursionError:
        raise LearnError(f"{what} is not valid JSON: it nests too deeply") from None
    except ValueError as e:
        # JSONDecodeError is a ValueError, and so is an integer of more than 4300 digits
        raise LearnError(f"{what} is not valid JSON: {e}") from None


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    counts = Counter(k for k, _ in pairs)
    repeated = sorted(k for k, n in counts.items() if n > 1)
    if repeated:
        raise LearnError(f"key {repeated[0]!r} appears more than once")
    return dict(pairs)


@numba.njit(cache=True, nogil=True)
def encode_rows(S, out, shared_columns, lane_columns, lane_offsets, lane_strides, lane_bases,
                used, n_bins, bias_index):  # fmt: skip
    """Write the active indices of each row of ``S`` into ``out``; -1, or the first NaN row.

    ``S`` (T, n_inputs) float64; ``out`` (T, n_active) int64. The tilings of every array
    are *lanes*, ``k * n_tilings + tiling`` (n_lanes = n_arrays * n_tilings), and each axis
    is computed for all lanes in one vectorised loop: ``lane_columns`` (max_dims, n_lanes)
    int64 the column each lane reads on each axis (an array with fewer axes repeats a column
    it reads), ``lane_offsets`` (max_dims, n_lanes) float64 the tiling offsets in tile
    widths, ``lane_strides`` (max_dims, n_lanes) float64 ``n_bins ** axis`` (0 where an
    array has no such axis), ``lane_bases`` (n_lanes,) int64 the first index of each
    tiling; ``shared_columns`` (max_dims,) int64 the column every lane reads on an axis, or
    -1 (the paper's four servo positions are shared: no gather). ``used`` int64 the columns
    read; ``bias_index`` -1 for no bias. Rows from the returned one on are left unspecified.
    """
    n_axes, n_lanes = lane_offsets.shape
    top = float(n_bins - 1)
    scaled = np.zeros(S.shape[1])
    within = np.empty(n_lanes)
    values = np.empty(n_lanes)
    for t in range(S.shape[0]):
        for n in range(used.shape[0]):
            v = S[t, used[n]]
            if np.isnan(v):
                return t
            scaled[used[n]] = min(max(v, 0.0), 1.0) * n_bins
        for j in range(n_lanes):
            within[j] = 0.0
        # the tile numbers (scaled + offset >= 0: the floor) and their weighted sum, in
        # float64: exact below 2**53, and faster than 64-bit integer multiplies
        for a in range(n_axes):
            column = shared_columns[a]
            if column >= 0:
                v = scaled[column]
                for j in range(n_lanes):
                    within[j] += min(np.floor(v + lane_offsets[a, j]), top) * lane_strides[a, j]
            else:
                for j in range(n_lanes):
                    values[j] = scaled[lane_columns[a, j]]
                for j in range(n_lanes):
                    c = np.floor(values[j] + lane_offsets[a, j])
                    within[j] += min(c, top) * lane_strides[a, j]
        for j in range(n_lanes):
            out[t, j] = lane_bases[j] + int(within[j])
        if bias_index >= 0:
            out[t, n_lanes] = bias_index
    return -1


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
        self.dims = np.zeros(n_arrays, dtype=np.int64)
        self.bases = np.zeros(n_arrays, dtype=np.int64)
        base = 0
        for k, array in enumerate(cfg.arrays):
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
        # the kernel's layout (see encode_rows): one lane per tiling of every array
        n_lanes = n_arrays * cfg.n_tilings
        self._lane_columns = np.zeros((max_dims, n_lanes), dtype=np.int64)
        self._lane_offsets = np.zeros((max_dims, n_lanes))
        self._lane_strides = np.zeros((max_dims, n_lanes))
        self._lane_bases = self.tile_bases.reshape(-1).copy()
        self._shared_columns = np.full(max_dims, -1, dtype=np.int64)
        for k, array in enumerate(cfg.arrays):
            lanes = slice(k * cfg.n_tilings, (k + 1) * cfg.n_tilings)
            for a in range(max_dims):
                if a < len(array):
                    self._lane_columns[a, lanes] = array[a]
                    self._lane_offsets[a, lanes] = self.offsets[k, :, a]
                    self._lane_strides[a, lanes] = self.strides[a]
                else:
                    self._lane_columns[a, lanes] = array[0]
        for a in range(max_dims):
            columns = {array[a] if a < len(array) else -1 for array in cfg.arrays}
            if len(columns) == 1 and -1 not in columns:
                self._shared_columns[a] = columns.pop()
        for a in (
            self.dims, self.bases, self.offsets, self.tile_bases, self.strides,
            self.used_columns, self._lane_columns, self._lane_offsets, self._lane_strides,
            self._lane_bases, self._shared_columns,
        ):  # fmt: skip
            a.setflags(write=False)

    def kernel_args(self) -> tuple:
        """The arrays and scalars :func:`encode_rows` takes after ``S`` and ``out``."""
        return (
            self._shared_columns,
            self._lane_columns,
            self._lane_offsets,
            self._lane_strides,
            self._lane_bases,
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
