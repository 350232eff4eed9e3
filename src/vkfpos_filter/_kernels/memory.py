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


@njit(cache=True, nogil=True)
def keep_alive(arrays):
    """Nothing: a use of ``arrays`` (a tuple) after the code that takes unmanaged views of them, so that
    numba, which frees an array after its last use, frees them only here. A kernel that makes its own
    scratch and takes unmanaged views of it must keep the scratch so: its name rebound to a view, the
    array's memory would be freed under the view (and reused by another thread: a crash there)."""
    return len(arrays)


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
