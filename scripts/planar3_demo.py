"""Demo: the paper's 3-link arm, its constant inertia, and the disturbance torque along a motion.

    python scripts/planar3_demo.py

Loads ``robots/planar3/planar3.urdf`` into Pinocchio, prints D-hat next to the
paper's eqs (6)-(8), then moves the end effector along the paper's straight
line (quintic time scaling, 1.01 s) with joint 3 held at its initial 30 deg,
the dependent joints 1-2 solved by inverse kinematics, and prints the joint
torque tau, the disturbance torque tau_d and P1 = |tau_d|^2, P2 = |tau|^2.
"""

from __future__ import annotations

import numpy as np

from jdt_pin import RedundancyMap
from jdt_pin.problem.paper import LINK_LENGTHS, LINK_MASSES, paper_robot, paper_task


def paper_constant_inertia() -> np.ndarray:
    """Paper eqs (6)-(8)."""
    (l1, l2, l3), (m1, m2, m3) = LINK_LENGTHS, LINK_MASSES
    return np.array(
        [
            l1**2 * m1 / 3 + l1**2 * m2 + l2**2 * m2 / 3 + l1**2 * m3 + l2**2 * m3 + l3**2 * m3 / 3,
            l2**2 * m2 / 3 + l2**2 * m3 + l3**2 * m3 / 3,
            l3**2 * m3 / 3,
        ]
    )


def main() -> None:
    robot = paper_robot()
    task, q0 = paper_task(robot)
    rmap = RedundancyMap(task, ["joint3"])
    print(robot)
    print(f"task: {task}")
    print(f"start {task.reference(0).position.round(4)} m -> end {task.reference(task.duration).position} m")
    print("\nconstant inertia D-hat [kg m^2]:")
    print(f"  Pinocchio (CRBA):  {robot.constant_inertia()}")
    print(f"  paper eqs (6)-(8): {paper_constant_inertia()}")

    times = np.linspace(0.0, task.duration, 203)
    sols = rmap.trace(times, np.full(times.shape, q0[2]), q0, max_jump=0.1)
    bad = [s for s in sols if not s.ok]
    if bad:
        raise SystemExit(f"inverse kinematics failed: {bad[0].reason}")
    q = np.array([s.q for s in sols])
    motion = [rmap.joint_motion(qk, t, 0.0, 0.0) for qk, t in zip(q, times)]
    v = np.array([m[0] for m in motion])
    a = np.array([m[1] for m in motion])
    terms = robot.disturbance_terms(q, v, a)
    P1 = np.sum(terms.disturbance**2, axis=1)
    P2 = np.sum(terms.torque**2, axis=1)

    print("\nmotion with joint 3 held at 30 deg (angles in deg, torques in N m):")
    print(f"{'t [s]':>6} {'th1':>7} {'th2':>7} {'th3':>6} | {'tau1':>8} {'tau2':>8} {'tau3':>8} | "
          f"{'td1':>8} {'td2':>8} {'td3':>8} | {'P1':>8} {'P2':>8}")
    for k in range(0, len(times), 20):
        th = np.rad2deg(q[k])
        print(
            f"{times[k]:6.3f} {th[0]:7.2f} {th[1]:7.2f} {th[2]:6.1f} | "
            + " ".join(f"{x:8.3f}" for x in terms.torque[k]) + " | "
            + " ".join(f"{x:8.3f}" for x in terms.disturbance[k])
            + f" | {P1[k]:8.2f} {P2[k]:8.2f}"
        )
    print(f"\nintegral of P1 = {np.trapezoid(P1, times):.4f} N^2 m^2 s, "
          f"integral of P2 = {np.trapezoid(P2, times):.4f} N^2 m^2 s")
    print(f"peak P1 = {P1.max():.3f}, peak P2 = {P2.max():.3f} [N^2 m^2]")


if __name__ == "__main__":
    main()
