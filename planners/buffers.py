"""Array views carved out of one buffer in compiled code: ``carve`` (a numba intrinsic: the view's
data pointer, shape and C strides, no checks) and ``take`` (the next view of a buffer filled in
order). The compiled solve unpacks its packed inputs with them and takes an evaluation's work
arrays from three allocations instead of one each (each allocation and slice is code that runs
once per solve, from a cold cache in the bench: docs/planning.md)."""

from __future__ import annotations

from numba import njit
from numba.core import cgutils, types
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


@intrinsic
def carve(typingctx, buf, start, shape):
    """The C-contiguous view of buf (1-D) from element ``start`` with ``shape`` (a tuple of
    ints), as ``buf[start:start + prod(shape)].reshape(shape)`` but without its checks and
    normalizations (the caller knows the view lies inside buf): a handful of instructions where
    the slice and reshape take ~100."""
    if not (isinstance(buf, types.Array) and buf.ndim == 1 and buf.layout == "C"
            and isinstance(start, types.Integer) and isinstance(shape, types.UniTuple)
            and isinstance(shape.dtype, types.Integer)):
        return None
    nd = shape.count
    view = types.Array(buf.dtype, nd, "C")

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        intp = context.get_value_type(types.intp)
        shapes = [context.cast(builder, v, shape.dtype, types.intp) for v in cgutils.unpack_tuple(builder, args[2], nd)]
        strides, stride = [None] * nd, src.itemsize
        for i in reversed(range(nd)):  # C order: the last axis is contiguous
            strides[i] = stride
            stride = builder.mul(stride, shapes[i])
        data = builder.gep(src.data, [context.cast(builder, args[1], start, types.intp)], inbounds=True)
        out = make_array(view)(context, builder)
        populate_array(out, data=data, shape=cgutils.pack_array(builder, shapes, intp),
                       strides=cgutils.pack_array(builder, strides, intp), itemsize=src.itemsize,
                       meminfo=src.meminfo, parent=src.parent)
        return impl_ret_borrowed(context, builder, view, out._getvalue())

    return view(buf, start, shape), codegen


@njit(cache=True, inline="always")
def take(buf, at, shape):
    """(the view of buf at element ``at`` with ``shape``, the element after it): consecutive
    views of a buffer sized for all of them, without a bounds check (``komo.kernels.new_state``
    checks where its views end against its buffers' sizes before writing through them)."""
    n = 1
    for s in shape:
        n *= s
    return carve(buf, at, shape), at + n
