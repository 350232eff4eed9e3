"""The EKF forward pass over whole sequences: the compiled mirror of :mod:`vkfpos_filter.filtering.ekf`.

Each step runs the equations of :func:`vkfpos_filter.filtering.ekf.predict` and
:func:`vkfpos_filter.filtering.ekf.update`
and the sequence policy of :func:`vkfpos_filter.filtering.forward.forward_pass` (start at the first APR, gate,
count rejections, re-initialize) inline; ``tests/kernels/test_kernels.py`` pins both to the numpy reference to
1e-10.
"""

import numpy as np
from numba import njit

from ..filtering.forward import ITERATION_TOL, ForwardPass
from .lie import (
    adjoint_inv_into,
    compose_into,
    exp_into,
    inverse_into,
    jl_inv_into,
    jr_into,
    jr_inv_into,
    log_into,
    measurement_into,
)
from .linalg import (
    cholesky,
    cholesky_solve_into,
    cholesky_solve_vector_into,
    dot,
    matmul6,
    matmul6_block,
    matmul6_by_block,
    matmul6_by_blockdiag,
    sandwich_block,
    symmetric_product_block,
)
from .memory import copy_into, copy_vector_into, keep_alive, unmanaged


@njit(cache=True)
def _joseph_into(IKH, IKHP, K, KR, out):
    """out = (I - K H) P (I - K H)^T + K R K^T (exactly symmetric) from IKH = I - K H, IKHP = (I - K H) P
    and KR = K R."""
    for i in range(6):
        for j in range(i, 6):
            acc = 0.0
            for k in range(6):
                acc += IKHP[i, k] * IKH[j, k] + KR[i, k] * K[j, k]
            out[i, j] = out[j, i] = acc


@njit(cache=True)
def _gain_into(P, Rm, H, HP, S, L, d, KT, K):
    """S = H P H^T + R, its Cholesky factor L (1 / diag in d) and the gain K = P H^T S^-1 (K^T = S^-1 H P).

    H is block upper triangular, as every SE(3) Jacobian and their products are.
    """
    matmul6_block(H, P, HP)
    symmetric_product_block(HP, H, S)
    for i in range(6):
        for j in range(6):
            S[i, j] += Rm[i, j]
    cholesky(S, L, d)
    copy_into(HP, KT)
    cholesky_solve_into(L, d, KT)
    for i in range(6):
        for j in range(6):
            K[i, j] = KT[j, i]


@njit(cache=True)
def _predict_into(x_prev, p_prev, U, Q, F, x, p, m6):
    """X^- = X U, P^- = F P F^T + Q (vkfpos_filter.filtering.ekf.predict), from x_prev, p_prev into x, p; m6 is
    (2, 6, 6) scratch."""
    compose_into(x_prev, U, x)
    sandwich_block(F, p_prev, m6[0], m6[1])
    for i in range(6):
        for j in range(6):
            p[i, j] = m6[0, i, j] + Q[i, j]


@njit(cache=True)
def _update_into(x, p, Z, Rm, block_diagonal, threshold, iterations, m6, v6, m4, m3):
    """One correction of x, p in place (vkfpos_filter.filtering.ekf.update); returns accepted, nis. ``block_diagonal``:
    Rm has no translation-rotation terms (as from a pose vector's variances), which the Joseph form skips.

    Scratch: m6 (10, 6, 6), v6 (5, 6), m4 (4, 4, 4) (m4[2] unused: the caller's Z), m3 (4, 3, 3), passed as
    plain arrays (a tuple of arrays costs a reference count per member and call).
    """
    H, HP, S, L, KT, K, IKH, A, B, J = m6[0], m6[1], m6[2], m6[3], m6[4], m6[5], m6[6], m6[7], m6[8], m6[9]
    r, delta, e, y, d = v6[0], v6[1], v6[2], v6[3], v6[4]
    T, E, W = m4[0], m4[1], m4[3]
    inverse_into(x, T)
    compose_into(T, Z, E)
    log_into(E, r)  # r = Log((X^-)^-1 Z)
    jl_inv_into(r, H, m3)  # H = Jl^-1(r)
    _gain_into(p, Rm, H, HP, S, L, d, KT, K)
    copy_vector_into(r, y)
    cholesky_solve_vector_into(L, d, y)
    nis = dot(r, y)  # r^T S^-1 r
    if not nis <= threshold:  # a NaN NIS (S not positive definite) is rejected too
        return False, nis
    for i in range(6):
        delta[i] = dot(K[i], r)  # delta = K r
    if iterations > 1:
        inverse_into(Z, T)
        compose_into(T, x, E)  # Z^-1 X^-, the same in every iteration
    for _ in range(iterations - 1):
        exp_into(delta, W)
        compose_into(E, W, T)
        log_into(T, e)  # e_i = Log(Z^-1 X^- Exp(delta_i))
        jr_inv_into(e, A, m3)
        jr_into(delta, B, m3)
        matmul6(A, B, H)  # H_i = Jr^-1(e_i) Jr(delta_i)
        _gain_into(p, Rm, H, HP, S, L, d, KT, K)
        for i in range(6):
            y[i] = dot(H[i], delta) - e[i]  # H_i delta_i - e_i
        converged = True
        for i in range(6):
            step = dot(K[i], y)  # delta_{i+1} = K_i (H_i delta_i - e_i)
            converged = converged and abs(step - delta[i]) < ITERATION_TOL
            e[i] = step
        copy_vector_into(e, delta)
        if converged:
            break
    # Joseph form, then the reset to the chart of X^- Exp(delta): P = Jr(delta) P^+ Jr(delta)^T
    matmul6_by_block(K, H, IKH)
    for i in range(6):
        for j in range(6):
            IKH[i, j] = (1.0 if i == j else 0.0) - IKH[i, j]
    matmul6(IKH, p, A)  # (I - K H) P^-
    if block_diagonal:
        matmul6_by_blockdiag(K, Rm, B)  # K R
    else:
        matmul6(K, Rm, B)
    _joseph_into(IKH, A, K, B, S)
    jr_into(delta, J, m3)
    sandwich_block(J, S, p, A)
    exp_into(delta, E)
    compose_into(x, E, T)  # X = X^- Exp(delta)
    copy_into(T, x)
    return True, nis


@njit(cache=True, nogil=True)
def forward_into(
    apr_pose, apr_var, valid, rpr_pose, rpr_var, threshold, reinit_after, iterations, keep_priors,
    out_X, out_P, out_X_prior, out_P_prior, nis, accepted, start,
):  # fmt: skip
    """The EKF over sequences (B, ...) of :func:`ekf_forward`, into its result arrays; time outside, batch
    inside (memory order), on scratch arrays of its own. Releases the GIL, so that blocks of a batch run
    on threads (a numba parallel loop would cost seconds of compiling on the first call)."""
    B, N = valid.shape
    rejections = np.zeros(B, np.int64)
    for b in range(B):
        start[b] = 0
        while not valid[b, start[b]]:
            start[b] += 1
    scratch = (np.empty((13, 6, 6)), np.empty((4, 4, 4)), np.empty((4, 3, 3)), np.empty((6, 6)))
    # unmanaged views (see unmanaged) of the arrays the loop takes views of, all of which outlive it:
    # arguments, results, and scratch the loop itself indexes
    apr_pose, apr_var = unmanaged(apr_pose), unmanaged(apr_var)
    rpr_pose, rpr_var = unmanaged(rpr_pose), unmanaged(rpr_var)
    X, P, X_prior, P_prior = unmanaged(out_X), unmanaged(out_P), unmanaged(out_X_prior), unmanaged(out_P_prior)
    m6, m4, m3, v6 = unmanaged(scratch[0]), unmanaged(scratch[1]), unmanaged(scratch[2]), unmanaged(scratch[3])
    Z, R, U, Q, F = m4[2], m6[10], m4[1], m6[11], m6[12]
    var = v6[5]
    for k in range(N):
        for b in range(B):
            k0 = start[b]
            x, p = X[b, k], P[b, k]
            if k <= k0:  # frames up to the first APR wait at it
                measurement_into(apr_pose[b, k0], apr_var[b, k0], x, p, m3[0], var)
                accepted[b, k] = k == k0
            else:
                measurement_into(rpr_pose[b, k - 1], rpr_var[b, k - 1], U, Q, m3[0], var)
                adjoint_inv_into(U, F)
                _predict_into(X[b, k - 1], P[b, k - 1], U, Q, F, x, p, m6)
            if keep_priors:
                copy_into(x, X_prior[b, k])
                copy_into(p, P_prior[b, k])
            if k > k0 and valid[b, k]:
                measurement_into(apr_pose[b, k], apr_var[b, k], Z, R, m3[0], var)
                accepted[b, k] = _correct_into(
                    x, p, Z, R, True, threshold, iterations, reinit_after, rejections, b, nis[b], k, m6, v6, m4, m3
                )
    keep_alive(scratch)  # the scratch outlives its unmanaged views


@njit(cache=True)
def _correct_into(
    x, p, Z, R, block_diagonal, threshold, iterations, reinit_after, rejections, b, nis, k, m6, v6, m4, m3
):
    """The gated correction of frame k of sequence b in place, with the policy's count of consecutive
    rejections and its re-initialization from the APR; writes nis[k] and returns whether it was accepted."""
    ok, nis[k] = _update_into(x, p, Z, R, block_diagonal, threshold, iterations, m6, v6, m4, m3)
    rejections[b] = 0 if ok else rejections[b] + 1
    if reinit_after > 0 and rejections[b] >= reinit_after:
        copy_into(Z, x)
        copy_into(R, p)
        rejections[b] = 0
    return ok


@njit(cache=True, nogil=True)
def _tangent_forward_into(
    Z, R, valid, U, Q, threshold, reinit_after, iterations, out_X, out_P, out_X_prior, out_P_prior, nis, accepted,
    start,
):  # fmt: skip
    """:func:`forward_into` on inputs already in the tangent space: APR poses and covariances Z, R
    (B, N, 4, 4), (B, N, 6, 6) and RPR motions U, Q (B, N - 1, ...), as vkfpos_filter.filtering.forward.forward_pass
    takes them, with covariances of any structure; keeps the priors."""
    B, N = valid.shape
    rejections = np.zeros(B, np.int64)
    scratch = (np.empty((13, 6, 6)), np.empty((4, 4, 4)), np.empty((4, 3, 3)), np.empty((6, 6)))
    Z, R, U, Q = unmanaged(Z), unmanaged(R), unmanaged(U), unmanaged(Q)
    X, P, X_prior, P_prior = unmanaged(out_X), unmanaged(out_P), unmanaged(out_X_prior), unmanaged(out_P_prior)
    m6, m4, m3, v6 = unmanaged(scratch[0]), unmanaged(scratch[1]), unmanaged(scratch[2]), unmanaged(scratch[3])
    F = m6[12]
    for b in range(B):
        start[b] = 0
        while not valid[b, start[b]]:
            start[b] += 1
        k0 = start[b]
        for k in range(N):
            x, p = X[b, k], P[b, k]
            if k <= k0:  # frames up to the first APR wait at it
                copy_into(Z[b, k0], x)
                copy_into(R[b, k0], p)
                accepted[b, k] = k == k0
            else:
                adjoint_inv_into(U[b, k - 1], F)
                _predict_into(X[b, k - 1], P[b, k - 1], U[b, k - 1], Q[b, k - 1], F, x, p, m6)
            copy_into(x, X_prior[b, k])
            copy_into(p, P_prior[b, k])
            if k > k0 and valid[b, k]:
                accepted[b, k] = _correct_into(x, p, Z[b, k], R[b, k], False, threshold, iterations, reinit_after,
                                               rejections, b, nis[b], k, m6, v6, m4, m3)  # fmt: skip
    keep_alive(scratch)  # the scratch outlives its unmanaged views


def ekf_forward(
    apr_pose, apr_var, valid, rpr_pose, rpr_var, threshold, reinit_after, iterations, keep_priors, blocks
):  # fmt: skip
    """The EKF over pose vectors (B, N, 6) and their block or per-axis variances (B, N, 2 | 6) (N - 1 for
    the RPR), and valid (B, N), all C-contiguous.

    reinit_after < 0 means never. Returns X, P, nis, accepted, X_prior, P_prior (batch-major: (B, N, ...))
    and start, the fields of vkfpos_filter.filtering.forward.ForwardPass. Each step converts its own APR and RPR into
    the tangent space (Z, R, U, Q, F), so nothing of size (N, B, 6, 6) goes through memory but the
    results; the batch is cut into ``blocks`` that run on numba's thread count, each in place on scratch
    arrays (at 6x6, allocating temporaries costs more than the arithmetic) through views of unmanaged
    arrays (see memory.unmanaged).
    """
    from concurrent.futures import ThreadPoolExecutor

    from numba import get_num_threads

    B, N = valid.shape
    out_X, out_P = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    prior_shape = (B, N) if keep_priors else (B, 1)
    out_X_prior, out_P_prior = np.empty(prior_shape + (4, 4)), np.empty(prior_shape + (6, 6))
    nis, accepted = np.full((B, N), np.nan), np.zeros((B, N), np.bool_)
    start = np.zeros(B, np.int64)
    inputs = (apr_pose, apr_var, valid, rpr_pose, rpr_var)
    outputs = (out_X, out_P, out_X_prior, out_P_prior, nis, accepted, start)

    def run(span):
        a, b = span
        forward_into(*(x[a:b] for x in inputs), threshold, reinit_after, iterations, keep_priors,
                      *(y[a:b] for y in outputs))  # fmt: skip

    edges = np.linspace(0, B, max(1, min(B, blocks)) + 1).astype(int)
    spans = [(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
    threads = min(get_num_threads(), len(spans))
    if threads <= 1:
        for span in spans:
            run(span)
    else:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(run, spans))
    if not keep_priors:
        out_X_prior, out_P_prior = out_X_prior[:1, :1], out_P_prior[:1, :1]
    return out_X, out_P, nis, accepted, out_X_prior, out_P_prior, start


@njit(cache=True)
def scaled_variances(log_var, factor):
    """Variances exp(log_var) * factor (w,) of log-variances and per-column factors (w,): the network's, as
    :func:`vkfpos_filter.fusion.sequences.filter_sequence` scales them."""
    var = np.empty(log_var.shape[0])
    for i in range(log_var.shape[0]):
        var[i] = np.exp(log_var[i]) * factor[i]
    return var


@njit(cache=True)
def ekf_step_into(
    x_prev, p_prev, rpr_pose, rpr_log_var, rpr_factor, apr_pose, apr_log_var, apr_factor, threshold, iterations,
    x, p, x_prior, p_prior, F, Q, m6, m4, m3, v6,
):  # fmt: skip
    """One step of :func:`forward_into` for one sequence (its exact operations): predict frame k from
    x_prev, p_prev with the RPR pose vector and variances (:func:`scaled_variances`), keep the prior
    (x_prior, p_prior) and the motion's F = Ad(U^-1) and Q, then correct with the APR. Writes x, p; returns
    (accepted, nis). Scratch: m6 (13, 6, 6), m4 (4, 4, 4), m3 (4, 3, 3), v6 (6, 6)."""
    var = v6[5]
    U, Z, R = m4[1], m4[2], m6[10]
    measurement_into(rpr_pose, scaled_variances(rpr_log_var, rpr_factor), U, Q, m3[0], var)
    adjoint_inv_into(U, F)
    _predict_into(x_prev, p_prev, U, Q, F, x, p, m6)
    copy_into(x, x_prior)
    copy_into(p, p_prior)
    measurement_into(apr_pose, scaled_variances(apr_log_var, apr_factor), Z, R, m3[0], var)
    return _update_into(x, p, Z, R, True, threshold, iterations, m6, v6, m4, m3)


@njit(cache=True)
def ekf_start_into(apr_pose, apr_log_var, apr_factor, x, p, m3, v6):
    """The first frame of :func:`forward_into`: x, p = the APR's pose and tangent covariance."""
    measurement_into(apr_pose, scaled_variances(apr_log_var, apr_factor), x, p, m3[0], v6[5])


def step_scratch():
    """The scratch arrays (m6, m4, m3, v6) of :func:`ekf_step_into`."""
    return np.empty((13, 6, 6)), np.empty((4, 4, 4)), np.empty((4, 3, 3)), np.empty((6, 6))


def tangent_forward(Z, R, valid, U, Q, threshold, reinit_after, iterations):
    """The compiled :func:`vkfpos_filter.filtering.forward.forward_pass` of the EKF (gate ``threshold``,
    ``reinit_after`` < 0 for never) on tangent inputs (B, N, ...), C-contiguous float64: a ForwardPass with
    the priors."""
    B, N = valid.shape
    X, P = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    X_prior, P_prior = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    nis, accepted, start = np.full((B, N), np.nan), np.zeros((B, N), np.bool_), np.zeros(B, np.int64)
    _tangent_forward_into(Z, R, valid, U, Q, threshold, reinit_after, iterations, X, P, X_prior, P_prior, nis,
                          accepted, start)  # fmt: skip
    return ForwardPass(X, P, nis, accepted, X_prior, P_prior, start)


def compiled_forward_pass(apr, valid, rpr, options, keep_priors):
    """:func:`ekf_forward` on the inputs of vkfpos_filter.fusion.sequences (pose vectors and scaled variances,
    batch-major) under ``options`` (a FilterOptions): a vkfpos_filter.filtering.forward.ForwardPass."""
    from numba import get_num_threads

    reinit_after = -1 if options.reinit_after is None else int(options.reinit_after)
    X, P, nis, accepted, X_prior, P_prior, start = ekf_forward(
        apr.pose,
        apr.var,
        valid,
        rpr.pose,
        rpr.var,
        options.threshold,
        reinit_after,
        int(options.iterations),
        keep_priors,
        get_num_threads(),
    )
    if not keep_priors:
        X_prior = P_prior = None
    return ForwardPass(X, P, nis, accepted, X_prior, P_prior, start)
