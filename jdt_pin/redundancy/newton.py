"""Damped Newton steps for inverse kinematics, compiled with numba.

numpy's per-call overhead would dominate at this size.
"""

from __future__ import annotations

import numpy as np

from ..jit import njit


@njit(cache=True)
def damped_newton_step(jacobian, error, max_step, tolerance):
    """Damped Gauss-Newton step ``-(J^T J + mu I)^-1 J^T e`` with ``mu = (1e-3 |e|)^2``.

    Returns ``(step, |e|)``; the step is zero once ``|e| < tolerance`` and is
    scaled so that no component exceeds ``max_step``. A numerically singular
    system gives a non-finite step (the caller reports the node).
    """
    m, n = jacobian.shape
    e2 = 0.0
    for i in range(m):
        e2 += error[i] * error[i]
    norm = np.sqrt(e2)
    step = np.zeros(n)
    if norm < tolerance:
        return step, norm
    mu = (1e-3 * norm) ** 2
    A = np.empty((n, n))
    b = np.empty(n)
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc -= jacobian[k, i] * error[k]
        b[i] = acc
        for j in range(n):
            acc = 0.0
            for k in range(m):
                acc += jacobian[k, i] * jacobian[k, j]
            A[i, j] = acc
        A[i, i] += mu
    # Gaussian elimination with partial pivoting.
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(A[row, col]) > abs(A[pivot, col]):
                pivot = row
        if A[pivot, col] == 0.0:
            step[:] = np.nan
            return step, norm
        if pivot != col:
            for j in range(n):
                A[col, j], A[pivot, j] = A[pivot, j], A[col, j]
            b[col], b[pivot] = b[pivot], b[col]
        for row in range(col + 1, n):
            factor = A[row, col] / A[col, col]
            for j in range(col, n):
                A[row, j] -= factor * A[col, j]
            b[row] -= factor * b[col]
    for row in range(n - 1, -1, -1):
        acc = b[row]
        for j in range(row + 1, n):
            acc -= A[row, j] * step[j]
        step[row] = acc / A[row, row]
    largest = 0.0
    for i in range(n):
        largest = max(largest, abs(step[i]))
    if largest > max_step:
        for i in range(n):
            step[i] *= max_step / largest
    return step, norm
