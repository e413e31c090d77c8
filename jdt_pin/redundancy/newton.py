"""Damped Newton updates for inverse kinematics, compiled with numba.

numpy's per-call overhead (slicing, ``det``, ``dot``: a few µs each) would
dominate at this size, where one update is a few hundred flops.
"""

from __future__ import annotations

import numpy as np

from ..jit import njit


@njit(cache=True)
def _eliminate(A, b):
    """Gaussian elimination with partial pivoting of the square ``A`` (in place, rows of ``b`` swapped alike).

    Leaves ``A`` upper triangular and ``b`` reduced; returns det A (0.0 when
    a pivot column is zero, the elimination then stopped).
    """
    n = A.shape[0]
    det = 1.0
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(A[row, col]) > abs(A[pivot, col]):
                pivot = row
        if A[pivot, col] == 0.0:
            return 0.0
        if pivot != col:
            det = -det
            for j in range(n):
                A[col, j], A[pivot, j] = A[pivot, j], A[col, j]
            b[col], b[pivot] = b[pivot], b[col]
        det *= A[col, col]
        for row in range(col + 1, n):
            factor = A[row, col] / A[col, col]
            for j in range(col, n):
                A[row, j] -= factor * A[col, j]
            b[row] -= factor * b[col]
    return det


@njit(cache=True)
def damped_newton_update(jacobian, columns, error, max_step, tolerance):
    """One damped Gauss-Newton update of the joints ``columns`` of a task Jacobian, and that block's conditioning.

    With J_c = ``jacobian[:, columns]`` (m, k) and e = ``error`` (m,), the step
    is ``s = -(J_c^T J_c + mu I)^-1 J_c^T e`` with ``mu = (1e-3 |e|)^2``,
    scaled so that no component exceeds ``max_step`` [rad or m].

    Returns ``(dq, |e|, |s|^2, det J_c, |J_c|_F)``: dq (nv,) holds s at
    ``columns`` and zero elsewhere; the step is zero once ``|e| < tolerance``;
    a numerically singular system gives a non-finite step (the caller
    reports the node); ``det J_c`` is NaN unless J_c is square.
    """
    m = jacobian.shape[0]
    n = columns.shape[0]
    nv = jacobian.shape[1]
    e2 = 0.0
    for i in range(m):
        e2 += error[i] * error[i]
    norm = np.sqrt(e2)
    dq = np.zeros(nv)
    # det and Frobenius norm of the block (LU with partial pivoting on a copy)
    fro2 = 0.0
    B = np.empty((m, n))
    for i in range(m):
        for j in range(n):
            B[i, j] = jacobian[i, columns[j]]
            fro2 += B[i, j] * B[i, j]
    det = _eliminate(B, np.zeros(n)) if m == n else np.nan
    fro = np.sqrt(fro2)
    if norm < tolerance:
        return dq, norm, 0.0, det, fro
    mu = (1e-3 * norm) ** 2
    A = np.empty((n, n))
    b = np.empty(n)
    for i in range(n):
        ci = columns[i]
        acc = 0.0
        for k in range(m):
            acc -= jacobian[k, ci] * error[k]
        b[i] = acc
        for j in range(n):
            cj = columns[j]
            acc = 0.0
            for k in range(m):
                acc += jacobian[k, ci] * jacobian[k, cj]
            A[i, j] = acc
        A[i, i] += mu
    step = np.zeros(n)
    if _eliminate(A, b) == 0.0:  # numerically singular
        for i in range(n):
            dq[columns[i]] = np.nan
        return dq, norm, np.nan, det, fro
    for row in range(n - 1, -1, -1):
        acc = b[row]
        for j in range(row + 1, n):
            acc -= A[row, j] * step[j]
        step[row] = acc / A[row, row]
    largest = 0.0
    for i in range(n):
        largest = max(largest, abs(step[i]))
    scale = max_step / largest if largest > max_step else 1.0
    s2 = 0.0
    for i in range(n):
        dq[columns[i]] = step[i] * scale
        s2 += dq[columns[i]] * dq[columns[i]]
    return dq, norm, s2, det, fro
