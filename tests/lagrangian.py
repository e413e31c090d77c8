"""Independent closed-form dynamics of planar arms of uniform thin rods (sympy Lagrangian).

Used as the oracle for Pinocchio's CRBA/RNEA and for the disturbance-torque
split. Nothing here uses Pinocchio or jdt_pin.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import sympy as sp


@cache
def planar_rod_arm(lengths: tuple[float, ...], masses: tuple[float, ...], gravity_xy: tuple[float, float]):
    """Return numeric functions M(q), tau(q, v, a) and the constant part of diag(M).

    The arm: n uniform thin rods in the x-y plane, revolute joints about z,
    joint i+1 at the tip of rod i, rod inertia m l^2 / 12 about its centre.
    ``gravity_xy`` is the in-plane gravity vector [m/s^2].
    """
    n = len(lengths)
    q = sp.symbols(f"q0:{n}")
    v = sp.symbols(f"v0:{n}")
    a = sp.symbols(f"a0:{n}")
    g = sp.Matrix(gravity_xy)
    kinetic = 0
    potential = 0
    base = sp.Matrix([0, 0])
    angle = 0
    for i in range(n):
        angle = angle + q[i]
        direction = sp.Matrix([sp.cos(angle), sp.sin(angle)])
        com = base + sp.Rational(1, 2) * lengths[i] * direction
        com_vel = com.jacobian(q) * sp.Matrix(v)
        omega = sum(v[: i + 1])
        kinetic += sp.Rational(1, 2) * masses[i] * (com_vel.T * com_vel)[0]
        kinetic += sp.Rational(1, 2) * masses[i] * lengths[i] ** 2 / 12 * omega**2
        potential += -masses[i] * (g.T * com)[0]
        base = base + lengths[i] * direction
    lagrangian = kinetic - potential
    dL_dv = sp.Matrix([sp.diff(lagrangian, vi) for vi in v])
    tau = dL_dv.jacobian(q) * sp.Matrix(v) + dL_dv.jacobian(v) * sp.Matrix(a) - sp.Matrix(
        [sp.diff(lagrangian, qi) for qi in q]
    )
    mass_matrix = sp.hessian(kinetic, v)
    # Constant part of each diagonal entry: its Fourier constant term, read off
    # the exponential form (every exp(i k q) with k != 0 is a varying term).
    diag_const = []
    for i in range(n):
        expanded = sp.expand(mass_matrix[i, i].rewrite(sp.exp))
        constant = sum(t for t in sp.Add.make_args(expanded) if not t.has(sp.exp))
        diag_const.append(complex(sp.N(constant)).real)
    m_fun = sp.lambdify([q], mass_matrix, "numpy")
    tau_fun = sp.lambdify([q, v, a], tau, "numpy")
    return (
        lambda qq: np.array(m_fun(qq), dtype=float),
        lambda qq, vv, aa: np.array(tau_fun(qq, vv, aa), dtype=float).ravel(),
        np.array(diag_const),
    )
