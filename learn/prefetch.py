"""A software prefetch of one table row, for compiled kernels (LLVM's llvm.prefetch).

The whole-trial kernel knows the next step's features in advance; asking the memory system
for the rows it will read a step later hides most of a row's miss latency (the learner's
table is far larger than the caches, and a tile that becomes active is usually cold).
A prefetch is only a hint: it never faults and changes no value.
"""

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic


@intrinsic
def prefetch_row(typingctx, table, i):
    """Hint that row ``i`` of the 2-D C-contiguous float64 ``table`` will be read soon.

    Both ends of the row are requested, so a row that straddles two cache lines arrives
    whole.
    """
    if not (isinstance(table, types.Array) and table.ndim == 2 and isinstance(i, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        array_type = signature.args[0]
        array = context.make_array(array_type)(context, builder, args[0])
        row = context.cast(builder, args[1], signature.args[1], types.intp)
        last = builder.sub(
            cgutils.unpack_tuple(builder, array.shape, 2)[1], ir.Constant(row.type, 1)
        )
        zero = ir.Constant(row.type, 0)
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i8p, ir.IntType(32), ir.IntType(32), ir.IntType(32)])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        for column in (zero, last):
            ptr = cgutils.get_item_pointer2(
                context,
                builder,
                array.data,
                cgutils.unpack_tuple(builder, array.shape, 2),
                cgutils.unpack_tuple(builder, array.strides, 2),
                array_type.layout,
                [row, column],
            )
            # read, high temporal locality, data cache
            builder.call(
                fn,
                [
                    builder.bitcast(ptr, i8p),
                    ir.Constant(ir.IntType(32), 0),
                    ir.Constant(ir.IntType(32), 3),
                    ir.Constant(ir.IntType(32), 1),
                ],
            )
        return context.get_dummy_value()

    return types.void(table, i), codegen
