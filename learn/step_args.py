"""Everything one compiled step needs, in one object (a numba StructRef).

A per-step call from Python pays for unboxing each argument (about 0.1 us per array); the
rig calls ``Horde.step`` every 20 ms, with some 20 arrays and scalars. Packed in one
StructRef, which holds references to the same arrays, they cross into compiled code as one
argument: about 1.5 us less per step.
"""

# Compiled with numba's cache=True. The cache of a kernel holds the code of the kernels it
# calls from other modules and is not invalidated when only those change: after editing any
# kernel module of this package, delete the package's __pycache__ directory.

import numba
from numba.core import types
from numba.experimental import structref

FIELDS = (
    # the tile coder (see tiles.encode_rows)
    "shared_columns", "lane_columns", "lane_offsets", "lane_strides", "lane_bases", "used",
    "n_bins", "bias_index",
    # the learner (see lazy)
    "x", "x_next", "table", "frame", "counters", "hist_z", "hist_d", "p", "v_old",
    # resident features (see resident; scratch arrays last)
    "base", "acc", "entry", "since", "changed", "work",
    # the parameters
    "gamma", "decay", "alpha", "kind",
)  # fmt: skip


@structref.register
class StepArgsType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class StepArgs(structref.StructRefProxy):
    """The tile coder's arrays, the learner's arrays and the parameters of one Horde."""


structref.define_proxy(StepArgs, StepArgsType, list(FIELDS))


# fmt: off
@numba.njit(cache=True)
def pack_step_args(
    shared_columns, lane_columns, lane_offsets, lane_strides, lane_bases, used, n_bins,
    bias_index,
    x, x_next, table, frame, counters, hist_z, hist_d, p, v_old,
    base, acc, entry, since, changed, work,
    gamma, decay, alpha, kind,
):
    # fmt: on
    """A StepArgs over these arrays (shared, not copied) and parameters, in FIELDS order."""
    return StepArgs(
        shared_columns, lane_columns, lane_offsets, lane_strides, lane_bases, used, n_bins,
        bias_index,
        x, x_next, table, frame, counters, hist_z, hist_d, p, v_old,
        base, acc, entry, since, changed, work,
        gamma, decay, alpha, kind,
    )  # fmt: skip
