"""Two LLVM operations for the Numba kernels that Numba does not offer.

`prefetch(array, index)` asks the CPU to start loading the cache line of array[index] (index: an
integer, or a tuple of integers for an N-d array; for rows, the row's first element) and returns at
once. It changes no result and never faults, even for an index outside the array, so callers need
not bound-check it (they usually do, to avoid wasting a load). The compositing kernels read one
packed row per tile-list entry, at depth ranks that increase within a tile but skip: the hardware
prefetchers cannot guess those addresses, and each entry waited for its row (a large share of the
render kernel's time stalled on that load). Asking for the row of the entry a few places ahead hides
it.

`float32_from_bits(bits)` is the float32 whose bit pattern is the low 32 bits of the integer
`bits` (a reinterpretation, like ndarray.view, for one value): the vectorised exp builds its
power of two in the exponent field this way.
"""

from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

# llvm.prefetch(ptr, rw, locality, cache type): a read (0), kept in all cache levels (3), data (1).
_READ, _KEEP_IN_ALL_LEVELS, _DATA_CACHE = 0, 3, 1


@intrinsic
def prefetch(typingctx, array, index):
    """Prefetch the cache line of array[index]; index is an integer or a tuple of integers."""
    if not isinstance(array, types.Array):
        return None
    if isinstance(index, types.Integer):
        n_given = 1
    elif isinstance(index, types.BaseTuple) and all(isinstance(t, types.Integer) for t in index):
        n_given = len(index)
    else:
        return None
    if n_given > array.ndim:
        return None

    def codegen(context, builder, signature, args):
        array_type, index_type = signature.args
        ary = context.make_array(array_type)(context, builder, args[0])
        if isinstance(index_type, types.Integer):
            given = [context.cast(builder, args[1], index_type, types.intp)]
        else:
            items = cgutils.unpack_tuple(builder, args[1], len(index_type))
            given = [context.cast(builder, v, t, types.intp) for v, t in zip(items, index_type)]
        zero = context.get_constant(types.intp, 0)
        indices = given + [zero] * (array_type.ndim - len(given))  # a row: its first element
        pointer = cgutils.get_item_pointer(context, builder, array_type, ary, indices, wraparound=False)
        i32, byte_pointer = ir.IntType(32), ir.IntType(8).as_pointer()
        # one declaration per module, whatever the array's type: an i8 pointer
        fn_type = ir.FunctionType(ir.VoidType(), [byte_pointer, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fn_type, "llvm.prefetch.p0")
        pointer = builder.bitcast(pointer, byte_pointer)
        builder.call(fn, [pointer, i32(_READ), i32(_KEEP_IN_ALL_LEVELS), i32(_DATA_CACHE)])
        return context.get_dummy_value()

    return types.void(array, index), codegen


@intrinsic
def float32_from_bits(typingctx, bits):
    """The float32 with the bit pattern of the low 32 bits of the integer `bits`."""
    if not isinstance(bits, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        value = args[0]
        i32 = ir.IntType(32)
        if value.type.width > 32:
            value = builder.trunc(value, i32)
        elif value.type.width < 32:
            value = builder.zext(value, i32)
        return builder.bitcast(value, ir.FloatType())

    return types.float32(bits), codegen
