r"""The exact dynamics of a node as a polynomial in the independent velocity and acceleration.

At a node (q_ind, t) the whole arm's motion follows from the independent
joints' velocity w (r,) and acceleration u (r,), and everything is a low-order
polynomial in them (:meth:`jdt_pin.redundancy.RedundancyMap.dynamics_polynomials`
computes the coefficients exactly with Pinocchio). With
:math:`Q[w] = \sum_{jk} Q_{:,j,k} w_j w_k`:

* :math:`\dot q = v_0 + V_1 w`
* :math:`\ddot q = a_0 + a_1 w + a_2[w] + a_u u`
* :math:`\tau = \tau_0 + \tau_1 w + \tau_2[w] + \tau_u u`
* :math:`\tau_d = \tau_{d0} + \tau_{d1} w + \tau_{d2}[w] + \tau_{du} u`

:class:`NodePolynomial` holds these coefficients for one node or a batch of
nodes (any leading axes), declares their layout once (:meth:`NodePolynomial.layout`,
used to pack them into flat rows for tabulation) and evaluates them.
"""

from __future__ import annotations

import math
from functools import cache
from typing import NamedTuple

import numpy as np

from ..jit import njit

#: Field names and their trailing shape in terms of nv (joints) and r (independent joints).
_LAYOUT = (
    ("v0", "n"), ("v1", "nr"),
    ("a0", "n"), ("a1", "nr"), ("a2", "nrr"), ("a_u", "nr"),
    ("tau0", "n"), ("tau1", "nr"), ("tau2", "nrr"), ("tau_u", "nr"),
    ("taud0", "n"), ("taud1", "nr"), ("taud2", "nrr"), ("taud_u", "nr"),
)
#: Which coefficients make up each torque: (constant, linear in w, quadratic in w, linear in u).
TORQUES = {"tau": ("tau0", "tau1", "tau2", "tau_u"), "tau_d": ("taud0", "taud1", "taud2", "taud_u")}


class NodePolynomial(NamedTuple):
    """Polynomial coefficients of one node or of a batch of nodes; see the module docstring.

    Every field has the trailing shape given by :meth:`layout` — constants
    (nv,), linear and u terms (nv, r), quadratic terms (nv, r, r), symmetric
    in their last two axes — after the same leading (batch) axes.
    """

    v0: np.ndarray
    v1: np.ndarray
    a0: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    a_u: np.ndarray
    tau0: np.ndarray
    tau1: np.ndarray
    tau2: np.ndarray
    tau_u: np.ndarray
    taud0: np.ndarray
    taud1: np.ndarray
    taud2: np.ndarray
    taud_u: np.ndarray

    # -------------------------------------------------------------- layout
    @staticmethod
    def layout(nv: int, r: int) -> tuple[tuple[str, tuple[int, ...]], ...]:
        """Every field's name and trailing shape, in storage order."""
        return _layout(nv, r)

    @classmethod
    def width(cls, nv: int, r: int) -> int:
        """Number of floats one node's coefficients take when packed."""
        return sum(math.prod(shape) for _, shape in cls.layout(nv, r))

    def pack(self) -> np.ndarray:
        """The coefficients flattened into rows (n, :meth:`width`) for n nodes (one leading axis)."""
        n = self.v0.shape[0]
        return np.concatenate([getattr(self, name).reshape(n, -1) for name, _ in self.layout(*self.sizes)], axis=1)

    @classmethod
    def unpack(cls, rows: np.ndarray, nv: int, r: int) -> NodePolynomial:
        """The inverse of :meth:`pack`: rows (n, width) -> a batch of n nodes."""
        n, fields, start = rows.shape[0], [], 0
        for _, shape in cls.layout(nv, r):
            size = math.prod(shape)
            fields.append(rows[:, start : start + size].reshape(n, *shape))
            start += size
        return cls(*fields)

    @property
    def sizes(self) -> tuple[int, int]:
        """(nv, r)."""
        return self.v1.shape[-2], self.v1.shape[-1]

    # ---------------------------------------------------------- evaluation
    def velocity(self, w) -> np.ndarray:
        """Joint velocities (..., nv) for independent velocities ``w`` (..., r)."""
        return self.v0 + np.einsum("...ir,...r->...i", self.v1, np.asarray(w, dtype=float))

    def acceleration(self, w, u) -> np.ndarray:
        """Joint accelerations (..., nv) for independent velocities ``w`` and accelerations ``u`` (..., r)."""
        return _evaluate(self.a0, self.a1, self.a2, self.a_u, w, u)

    def torque(self, w, u) -> np.ndarray:
        """Joint torques τ (..., nv) [N·m or N] for independent velocities ``w`` and accelerations ``u``."""
        return _evaluate(self.tau0, self.tau1, self.tau2, self.tau_u, w, u)

    def disturbance(self, w, u) -> np.ndarray:
        """Joint disturbance torques τd (..., nv) [N·m or N] for ``w`` and ``u``."""
        return _evaluate(self.taud0, self.taud1, self.taud2, self.taud_u, w, u)

    def on_velocity_grid(self, torque: str, W: np.ndarray, u=None) -> np.ndarray:
        """``torque`` ("tau" or "tau_d") at n nodes × every velocity of ``W`` (n_vel, r), for one acceleration ``u``.

        Returns (n, n_vel, nv); ``u`` is None (zero acceleration), (r,) or
        broadcastable to (n, n_vel, r).
        """
        c0, c1, c2, cu = (getattr(self, name)[:, None] for name in TORQUES[torque])  # nodes x velocities
        W = np.asarray(W, dtype=float)
        return _evaluate(c0, c1, c2, cu, W[None], np.zeros(W.shape[1]) if u is None else u)

    def weighted_square(self, torque: str, weights: np.ndarray, W: np.ndarray):
        r"""Coefficients of :math:`P(u) = \sum_l w_l y_l^2` (y = ``torque``) in the acceleration u.

        For n nodes (one leading axis) and every velocity of ``W`` (n_vel, r):
        P = p0 + p1·u + uᵀ p2 u exactly, with p0 (n, n_vel), p1 (n, n_vel, r)
        and p2 (n, n_vel, r, r).
        """
        W = np.ascontiguousarray(W, dtype=float)
        weights = np.asarray(weights, float)
        if W.shape[1] == 1:  # one independent joint: the same sums with the r axes dropped, about 1.5x faster
            c0, c1, c2, cu = (np.ascontiguousarray(getattr(self, name)[(...,) + (0,) * k])
                              for name, k in zip(TORQUES[torque], (0, 1, 2, 1)))
            p0, p1, p2 = _weighted_square_r1(W[:, 0].copy(), c0, c1, c2, cu, weights)
            return p0, p1[..., None], p2[..., None, None]
        c0, c1, c2, cu = (np.ascontiguousarray(getattr(self, name)) for name in TORQUES[torque])
        return _weighted_square(W, c0, c1, c2, cu, weights)


@cache
def _layout(nv: int, r: int) -> tuple[tuple[str, tuple[int, ...]], ...]:
    sizes = {"n": nv, "r": r}
    return tuple((name, tuple(sizes[c] for c in spec)) for name, spec in _LAYOUT)


def _evaluate(c0, c1, c2, cu, w, u):
    w = np.asarray(w, dtype=float)
    u = np.asarray(u, dtype=float)
    return (c0 + np.einsum("...ir,...r->...i", c1, w) + np.einsum("...irs,...r,...s->...i", c2, w, w)
            + np.einsum("...ir,...r->...i", cu, u))


@njit(cache=True)
def _weighted_square(W, y0, y1, y2, yu, weights):
    """Kernel of :meth:`NodePolynomial.weighted_square`."""
    n, nv = y0.shape
    n_w, r = W.shape
    p0 = np.empty((n, n_w))
    p1 = np.empty((n, n_w, r))
    p2 = np.empty((n, n_w, r, r))
    for i in range(n):
        c = np.empty(nv)
        for j in range(n_w):
            s0 = 0.0
            for k in range(nv):
                value = y0[i, k]
                for d in range(r):
                    value += y1[i, k, d] * W[j, d]
                for d in range(r):
                    for e in range(r):
                        value += y2[i, k, d, e] * W[j, d] * W[j, e]
                c[k] = value
                s0 += weights[k] * value * value
            p0[i, j] = s0
            for d in range(r):
                s1 = 0.0
                for k in range(nv):
                    s1 += 2.0 * weights[k] * c[k] * yu[i, k, d]
                p1[i, j, d] = s1
                for e in range(r):
                    s2 = 0.0
                    for k in range(nv):
                        s2 += weights[k] * yu[i, k, d] * yu[i, k, e]
                    p2[i, j, d, e] = s2
    return p0, p1, p2


@njit(cache=True)
def _weighted_square_r1(w_grid, y0, y1, y2, yu, weights):
    """:func:`_weighted_square` for r = 1: coefficients (n, n_w) from y0..yu of shape (n, nv)."""
    n, nv = y0.shape
    n_w = w_grid.shape[0]
    p0 = np.empty((n, n_w))
    p1 = np.empty((n, n_w))
    p2 = np.empty((n, n_w))
    for i in range(n):
        for j in range(n_w):
            w = w_grid[j]
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for k in range(nv):
                c = y0[i, k] + y1[i, k] * w + y2[i, k] * w * w
                u = yu[i, k]
                s0 += weights[k] * c * c
                s1 += 2.0 * weights[k] * c * u
                s2 += weights[k] * u * u
            p0[i, j] = s0
            p1[i, j] = s1
            p2[i, j] = s2
    return p0, p1, p2
