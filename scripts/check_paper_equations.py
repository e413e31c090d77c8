"""Compare the paper's printed equations (6)-(11) with a symbolic Lagrangian derivation.

    python scripts/check_paper_equations.py      (needs sympy: pip install -e '.[test]')

The printed eqs (9)-(11) come from a scanned copy. Where the print shows a
joint angle or acceleration inside a velocity-product term (e.g. "theta_1
theta-ddot_3"), the dots were lost; this script reads those as the velocity
products they must be, and then reports every remaining difference between the
printed and the derived expressions.
"""

from __future__ import annotations

import sympy as sp

q1, q2, q3, d1, d2, d3 = sp.symbols("theta1 theta2 theta3 thetadot1 thetadot2 thetadot3")
l1, l2, l3, m1, m2, m3 = sp.symbols("l1 l2 l3 m1 m2 m3", positive=True)
q, dq = [q1, q2, q3], [d1, d2, d3]
C2, C3, C23, S2, S3, S23 = sp.cos(q2), sp.cos(q3), sp.cos(q2 + q3), sp.sin(q2), sp.sin(q3), sp.sin(q2 + q3)
half, third = sp.Rational(1, 2), sp.Rational(1, 3)


def derived():
    """Inertia matrix D and velocity terms h of the 3-rod arm, from its Lagrangian."""

    def e(angle):
        return sp.Matrix([sp.cos(angle), sp.sin(angle)])

    coms = [l1 / 2 * e(q1), l1 * e(q1) + l2 / 2 * e(q1 + q2), l1 * e(q1) + l2 * e(q1 + q2) + l3 / 2 * e(q1 + q2 + q3)]
    omegas = [d1, d1 + d2, d1 + d2 + d3]
    kinetic = 0
    for m, com, length, omega in zip((m1, m2, m3), coms, (l1, l2, l3), omegas):
        vel = com.jacobian(q) * sp.Matrix(dq)
        kinetic += half * m * (vel.T * vel)[0] + half * m * length**2 / 12 * omega**2
    D = sp.hessian(kinetic, dq).applyfunc(sp.simplify)
    dT = sp.Matrix([sp.diff(kinetic, v) for v in dq])
    h = dT.jacobian(q) * sp.Matrix(dq) - sp.Matrix([sp.diff(kinetic, x) for x in q])
    return D, h.applyfunc(sp.simplify)


PRINTED_D_HAT = [
    l1**2 * m1 / 3 + l1**2 * m2 + l2**2 * m2 / 3 + l1**2 * m3 + l2**2 * m3 + l3**2 * m3 / 3,  # (6)
    l2**2 * m2 / 3 + l2**2 * m3 + l3**2 * m3 / 3,  # (7)
    l3**2 * m3 / 3,  # (8)
]
A = m2 * l2 * S2 + 2 * m3 * l2 * S2 + m3 * l3 * S23
B = l2 * S3 + l1 * S23
PRINTED = {  # coefficient of each joint acceleration, and the velocity terms, per equation
    "(9) tau_d1": (
        [m2 * l1 * l2 * C2 + 2 * m3 * l1 * l2 * C2 + m3 * l2 * l3 * C3 + m3 * l1 * l3 * C23,
         third * m2 * l2**2 + m3 * l2**2 + third * m3 * l3**2 + half * m2 * l1 * l2 * C2 + m3 * l1 * l2 * C2
         + m3 * l2 * l3 * C3 + half * m3 * l1 * l3 * C23,
         third * m3 * l3**2 + half * m3 * l2 * l3 * C3 + half * m3 * l1 * l3 * C23],
        -m3 * l3 * d1 * d3 * B - m3 * l3 * d2 * d3 * B - half * m3 * l3 * d3**2 * B
        - d1 * d2 * l1 * A - half * d2**2 * l1 * A,
    ),
    "(10) tau_d2": (
        [third * m2 * l2**2 + m3 * l2**2 + third * m3 * l3**2 + half * m2 * l1 * l2 * C2 + m3 * l1 * l2 * C2
         + m3 * l2 * l3 * C3 + half * m3 * l1 * l3 * C23,
         m3 * l2 * l3 * C3,
         third * m3 * l3**2 + half * m3 * l2 * l3 * C3],
        -half * m3 * l2 * l3 * d1 * d3 * S3 - half * m3 * l2 * l3 * d2 * d3 * S3 - half * m3 * l2 * l3 * d3**2 * S3
        + half * l1 * d1**2 * A,
    ),
    "(11) tau_d3": (
        [third * m3 * l3**2 + half * m3 * l2 * l3 * C3 + half * m3 * l1 * l3 * C23,
         third * m3 * l3**2 + half * m3 * l2 * l3 * C3,
         0],
        half * m3 * l3 * (l2 * d1**2 * S3 + 2 * l2 * d1 * d2 * S3 + l2 * d2**2 * S3 + l1 * d1**2 * S23),
    ),
}


def main() -> int:
    D, h = derived()
    differences = 0
    for i in range(3):
        # Fourier constant term: the part of the exponential form free of exp(i k theta)
        expanded = sp.expand(D[i, i].rewrite(sp.exp))
        constant = sum(t for t in sp.Add.make_args(expanded) if not t.has(sp.exp))
        diff = sp.simplify(constant - PRINTED_D_HAT[i])
        differences += diff != 0
        status = "agrees" if diff == 0 else f"DIFFERS by {diff}"
        print(f"eq ({6 + i}) D-hat_{i + 1}{i + 1} {status}")
    for i, (name, (coefficients, velocity_terms)) in enumerate(PRINTED.items()):
        for j, printed in enumerate(coefficients):
            derived_coefficient = D[i, j] - (PRINTED_D_HAT[i] if i == j else 0)
            diff = sp.simplify(derived_coefficient - printed)
            status = "agrees" if diff == 0 else f"DIFFERS by {diff}"
            differences += diff != 0
            print(f"{name}: coefficient of thetaddot{j + 1} {status}")
        diff = sp.factor(sp.simplify(sp.expand(h[i] - velocity_terms)))
        status = "agree" if diff == 0 else f"DIFFER: derived - printed = {diff}"
        differences += diff != 0
        print(f"{name}: velocity terms (dots restored) {status}")
    print(f"\n{differences} difference(s) between the derivation and the printed equations")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
