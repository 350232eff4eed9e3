"""Memory helpers of the kernels: views without reference counts, copies without overlap checks."""

import numba
from numba import njit, types
from numba.extending import intrinsic


@intrinsic
def _data_pointer(typingctx, array):
    """The data pointer of an array, typed (a plain pointer: no reference to the array's owner)."""
    signature = types.CPointer(array.dtype)(array)

    def codegen(context, builder, signature, args):
        return context.make_array(signature.args[0])(context, builder, args[0]).data

    return signature, codegen


@njit(cache=True)
def unmanaged(a):
    """A view of the C-contiguous array ``a`` that numba does not reference-count; ``a`` must outlive it.

    Every view numba takes of an array (``X[b, k]``) and every array a compiled function receives
    costs an atomic increment and decrement of the owner's reference count, on a cache line that all
    threads share: in the EKF step they took about half the time. Views of an unmanaged array cost
    none.
    """
    if not a.flags.c_contiguous:
        raise ValueError("an unmanaged view needs a C-contiguous array")
    return numba.carray(_data_pointer(a), a.shape)


@njit(cache=True)
def copy_into(src, dst):
    """dst[...] = src for small 2-D arrays of one shape (a loop: numba's slice assignment checks for
    overlap and costs more than the copy)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True)
def copy_vector_into(src, dst):
    for i in range(src.shape[0]):
        dst[i] = src[i]
