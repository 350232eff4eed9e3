"""Small dense linear algebra for the kernels: fixed-size products that skip known zero blocks, and a
6x6 Cholesky solve, all without BLAS calls (at 6x6 a call costs more than the arithmetic)."""

import numpy as np
from numba import njit


@njit(cache=True)
def mm(A, B):
    """A @ B for small matrices, without a BLAS call."""
    C = np.empty((A.shape[0], B.shape[1]))
    matmul(A, B, C)
    return C


@njit(cache=True)
def mv(A, x):
    """A @ x for a small matrix and vector."""
    n, m = A.shape
    y = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += A[i, k] * x[k]
        y[i] = acc
    return y


@njit(cache=True)
def dot(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def matmul(A, B, out):
    """out = A @ B for small matrices (out must not alias A or B)."""
    n, m = A.shape
    p = B.shape[1]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def matmul6(A, B, out):
    """out = A @ B for 6x6 matrices (fixed sizes let the compiler unroll: 3x faster than matmul)."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def matmul6_transposed(A, B, out):
    """out = A @ B^T for 6x6 matrices."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += A[i, k] * B[j, k]
            out[i, j] = acc


@njit(cache=True)
def matmul3(A, B, out):
    """out = A @ B for 3x3 matrices."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def matmul6_block(A, B, out):
    """out = A @ B for 6x6 matrices with A = [[A11, A12], [0, A22]] in 3x3 blocks (Ad, SE(3) Jacobians)."""
    for i in range(6):
        k0 = 3 if i >= 3 else 0  # A[i, k] = 0 for i >= 3 > k
        for j in range(6):
            acc = 0.0
            for k in range(k0, 6):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def matmul6_by_block(A, B, out):
    """out = A @ B for 6x6 matrices with B = [[B11, B12], [0, B22]] in 3x3 blocks."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(3 if j < 3 else 6):  # B[k, j] = 0 for k >= 3 > j
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def matmul6_by_blockdiag(A, D, out):
    """out = A @ D for 6x6 matrices with D = blockdiag(D11, D22) in 3x3 blocks (a tangent covariance of
    per-axis pose-vector variances, see _tangent_covariance_into)."""
    for i in range(6):
        for j in range(6):
            k = 3 if j >= 3 else 0
            out[i, j] = A[i, k] * D[k, j] + A[i, k + 1] * D[k + 1, j] + A[i, k + 2] * D[k + 2, j]


@njit(cache=True)
def symmetric_product_block(A, B, out):
    """out = A @ B^T for 6x6 matrices whose product is symmetric (A = B M with M symmetric), with
    B = [[B11, B12], [0, B22]] in 3x3 blocks: the upper triangle is computed and mirrored."""
    for i in range(6):
        for j in range(i, 6):
            acc = 0.0
            for k in range(3 if j >= 3 else 0, 6):
                acc += A[i, k] * B[j, k]
            out[i, j] = out[j, i] = acc


@njit(cache=True)
def sandwich_block(A, M, out, tmp):
    """out = A M A^T (exactly symmetric) for 6x6 matrices, M symmetric, A = [[A11, A12], [0, A22]];
    tmp is 6x6 scratch."""
    matmul6_block(A, M, tmp)
    symmetric_product_block(tmp, A, out)


@njit(cache=True)
def cholesky(S, L, inv_diag):
    """Lower-triangular L with L L^T = S (6x6, symmetric positive definite) and 1 / diag(L)."""
    for i in range(6):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = np.sqrt(acc)
                inv_diag[i] = 1.0 / L[i, i]
            else:
                L[i, j] = acc * inv_diag[j]
        for j in range(i + 1, 6):
            L[i, j] = 0.0


@njit(cache=True)
def is_positive_definite(S):
    """Whether the symmetric 6x6 S is positive definite: its Cholesky factor has a positive diagonal (a
    non-positive pivot gives 0 or NaN there)."""
    L, inv_diag = np.empty((6, 6)), np.empty(6)
    cholesky(S, L, inv_diag)
    for i in range(6):
        if not (L[i, i] > 0.0 and np.isfinite(inv_diag[i])):
            return False
    return True


@njit(cache=True)
def cholesky_solve_vector_into(L, inv_diag, y):
    """y <- (L L^T)^-1 y in place, L (6, 6), y (6,) (no reshape: its error path costs seconds to compile)."""
    for i in range(6):  # L z = y
        acc = y[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc * inv_diag[i]
    for i in range(5, -1, -1):  # L^T x = z
        acc = y[i]
        for k in range(i + 1, 6):
            acc -= L[k, i] * y[k]
        y[i] = acc * inv_diag[i]


@njit(cache=True)
def cholesky_solve_into(L, inv_diag, B):
    """B <- (L L^T)^-1 B in place, L (6, 6), B (6, m); the columns are solved together (innermost loop)."""
    m = B.shape[1]
    for i in range(6):  # L Y = B
        for k in range(i):
            a = L[i, k]
            for c in range(m):
                B[i, c] -= a * B[k, c]
        for c in range(m):
            B[i, c] *= inv_diag[i]
    for i in range(5, -1, -1):  # L^T X = Y
        for k in range(i + 1, 6):
            a = L[k, i]
            for c in range(m):
                B[i, c] -= a * B[k, c]
        for c in range(m):
            B[i, c] *= inv_diag[i]
