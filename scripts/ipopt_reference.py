r"""An independent reference: the discretised problem of a planar arm solved by CasADi + IPOPT.

    python scripts/ipopt_reference.py planar3 [--preset default] [--criterion disturbance] [--start held|dp]

What a user would write instead of the DP: a direct transcription, solved by
an interior-point method from one start. Nothing of jdt_pin's dynamics,
inverse kinematics or optimisation is used — the arm's dynamics are derived
here from its Lagrangian (CasADi's symbolic derivatives of the kinetic energy
of the chain read from the URDF), the task is imposed on every joint as
equality constraints — so it checks the DP and its polish on the same
discretised problem:

* samples t_k = k dt, k = 0 … N, on the grid's stages (``Grid.stages``);
* variables: every joint's q_k, v_k (k <= N) and a_k (k < N);
* the task at every sample: tip position, J v_k = ẋ_d, J a_k + J̇ v_k = ẍ_d;
* the independent joints by exact double integration of a constant
  acceleration per step, x_k+1 = x_k + w_k dt + a_k dt²/2, w_k+1 = w_k + a_k dt;
  from the initial configuration at rest to rest at T (v_N = 0), the terminal
  position within its tolerance when the problem fixes one;
* every joint's position and speed limits, the effort limits when the problem
  enforces them, and the grid's bounds the DP and the polish honour: the
  independent control (torque or acceleration, k < N) and position ranges;
* objective Σ_{k<N} P(q_k, v_k, a_k) dt, P = Σ w_i τd,i² or Σ w_i τ_i², with
  τd = τ − D̂ a and D̂ the mean of diag D(q) over the joint angles (exact for
  these trigonometric polynomials).

The independent motion IPOPT returns is then re-evaluated by jdt_pin's
evaluator (:func:`jdt_pin.results.evaluate.evaluate_motion`), like every
result, so the DP, its polish and this reference are compared by one
evaluator; the script also prints IPOPT's own objective (independent
dynamics), which must agree with it.

Scope: planar serial arms of revolute joints about z in a horizontal plane
(the shipped ``planar3`` and ``planar4``, ``scripts/make_planar_arm_urdf.py``),
a planar task. Needs ``casadi`` (``pip install casadi``; ``make test``
installs it).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import casadi as ca
import numpy as np

from jdt_pin import load_problem, solve
from jdt_pin.results.evaluate import evaluate_motion, problem_meta


@dataclass(frozen=True)
class PlanarChain:
    """A planar serial arm: per link, the joint's offset along the previous link, mass, centre of mass, inertia.

    Attributes:
        offsets: Distance [m] from joint i-1 to joint i along link i-1's x axis (first: from the base).
        masses: Link masses [kg].
        coms: Centre of mass [m] along each link's x axis.
        inertias: Inertia [kg·m²] about z at each centre of mass.
        tip: Distance [m] of the end-effector frame along the last link's x axis.
        names: Joint names, base to tip.
    """

    offsets: tuple[float, ...]
    masses: tuple[float, ...]
    coms: tuple[float, ...]
    inertias: tuple[float, ...]
    tip: float
    names: tuple[str, ...]


def _xyz(element, tag="origin"):
    origin = element.find(tag)
    xyz = [0.0, 0.0, 0.0] if origin is None else [float(v) for v in origin.get("xyz", "0 0 0").split()]
    rpy = [0.0, 0.0, 0.0] if origin is None else [float(v) for v in origin.get("rpy", "0 0 0").split()]
    return xyz, rpy


def planar_chain(urdf_xml: str, ee_frame: str) -> PlanarChain:
    """The chain of a planar arm URDF (revolute joints about z, links along x); ValueError for anything else."""
    root = ET.fromstring(urdf_xml)
    links = {link.get("name"): link for link in root.findall("link")}
    by_parent = {j.find("parent").get("link"): j for j in root.findall("joint")}
    child_links = {j.find("child").get("link") for j in root.findall("joint")}
    link = next(name for name in links if name not in child_links)
    offsets, masses, coms, inertias, names = [], [], [], [], []
    tip = None
    while link in by_parent:
        joint = by_parent[link]
        xyz, rpy = _xyz(joint)
        if abs(xyz[1]) > 1e-12 or abs(xyz[2]) > 1e-12 or any(abs(a) > 1e-12 for a in rpy):
            raise ValueError(f"joint {joint.get('name')}: not a planar chain along x (origin {xyz}, rpy {rpy})")
        child = joint.find("child").get("link")
        if joint.get("type") == "fixed":
            if child == ee_frame or joint.get("name") == ee_frame:
                tip = xyz[0]
            link = child
            continue
        axis = [float(v) for v in joint.find("axis").get("xyz").split()]
        if joint.get("type") != "revolute" or axis != [0.0, 0.0, 1.0]:
            raise ValueError(f"joint {joint.get('name')}: only revolute joints about z are supported")
        inertial = links[child].find("inertial")
        com, com_rpy = _xyz(inertial)
        if abs(com[1]) > 1e-12 or any(abs(a) > 1e-12 for a in com_rpy):
            raise ValueError(f"link {child}: centre of mass off the link's x axis")
        offsets.append(xyz[0])
        masses.append(float(inertial.find("mass").get("value")))
        coms.append(com[0])
        inertias.append(float(inertial.find("inertia").get("izz")))
        names.append(joint.get("name"))
        link = child
    if tip is None:
        raise ValueError(f"no fixed frame {ee_frame!r} at the end of the chain")
    return PlanarChain(tuple(offsets), tuple(masses), tuple(coms), tuple(inertias), tip, tuple(names))


class ChainDynamics:
    """Tip position, its Jacobian and drift, and τ(q, v, a) of a :class:`PlanarChain` as CasADi functions.

    τ comes from the Euler-Lagrange equations of the kinetic energy (no
    potential: the arm moves in a horizontal plane): τ = ∂²T/∂v∂q v + ∂²T/∂v² a − ∂T/∂q.
    """

    def __init__(self, chain: PlanarChain):
        n = len(chain.masses)
        q, v, a = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("a", n)
        joint = ca.vertcat(chain.offsets[0], 0)  # joint i's position in the plane [m]
        previous = ca.vertcat(1, 0)  # the previous link's x axis
        angle = 0
        kinetic = 0
        for i in range(n):
            angle = angle + q[i]
            direction = ca.vertcat(ca.cos(angle), ca.sin(angle))
            if i > 0:
                joint = joint + chain.offsets[i] * previous
            com = joint + chain.coms[i] * direction
            com_velocity = ca.jacobian(com, q) @ v
            omega = ca.sum1(v[: i + 1])
            kinetic += 0.5 * chain.masses[i] * ca.dot(com_velocity, com_velocity) + 0.5 * chain.inertias[i] * omega**2
            previous = direction
        tip = joint + chain.tip * previous
        J = ca.jacobian(tip, q)
        dT_dv = ca.gradient(kinetic, v)
        tau = ca.jacobian(dT_dv, q) @ v + ca.jacobian(dT_dv, v) @ a - ca.gradient(kinetic, q)
        self.n = n
        self.tip = ca.Function("tip", [q], [tip])
        self.jacobian = ca.Function("J", [q], [J])
        self.drift = ca.Function("drift", [q, v], [ca.jacobian(J @ v, q) @ v])
        self.torque = ca.Function("tau", [q, v, a], [tau])
        self.mass_matrix = ca.Function("M", [q], [ca.jacobian(dT_dv, v)])
        # diag D(q) is a trigonometric polynomial of frequency <= 2 in each angle: its mean over
        # the angles 0, 2π/3, 4π/3 of every joint is its constant part exactly.
        nodes = [0.0, 2 * math.pi / 3, 4 * math.pi / 3]
        diagonals = [np.diag(np.array(self.mass_matrix(list(c)))) for c in itertools.product(nodes, repeat=n)]
        self.constant_inertia = np.mean(diagonals, axis=0)


@dataclass
class Reference:
    """IPOPT's answer: its status and objective (own dynamics), the time it took, the evaluator's result."""

    status: str
    objective: float
    seconds: float
    iterations: int
    result: object


def ipopt_reference(problem, preset="default", start=None, max_iter=3000, verbose=False) -> Reference:
    """Solve ``problem`` on the samples of ``preset`` by direct transcription (module docstring).

    Args:
        problem: A jdt_pin problem of a planar arm with a planar task.
        preset: The grid preset or a Grid (its samples and its control and position bounds).
        start: A result whose motion starts IPOPT (e.g. the DP's); None: every joint
            held at the initial configuration except as the task requires — the
            independent joints held, the others by jdt_pin's inverse kinematics.
        max_iter: IPOPT's iteration limit.
        verbose: Print IPOPT's log.
    """
    robot, task, rmap = problem.robot, problem.task, problem.redundancy
    if task.kind != "planar" or problem.robot.nq != problem.robot.nv:
        raise ValueError("the reference handles planar tasks of arms of revolute joints only")
    chain = planar_chain(robot.urdf_xml, task.frame)
    if list(chain.names) != list(robot.joint_names):
        raise ValueError(f"joints {robot.joint_names} do not form the chain {chain.names} (locked joints?)")
    dyn = ChainDynamics(chain)
    grid = problem.grid(preset)
    N, dt = grid.stages(task.duration)
    times = dt * np.arange(N + 1)
    n, ind = dyn.n, [int(i) for i in rmap.independent_index]
    refs = [task.reference(t) for t in times]

    if start is None:
        x0 = rmap.independent_coordinates(problem.q0)
        zeros = np.zeros((N + 1, rmap.r))
        start = evaluate_motion(problem, times, np.tile(x0, (N + 1, 1)), zeros, zeros, problem_meta(problem, "held"))
    if len(start.t) != N + 1:
        raise ValueError(f"the start has {len(start.t)} samples, the preset {N + 1}")

    opti = ca.Opti()
    Q, V, A = opti.variable(n, N + 1), opti.variable(n, N + 1), opti.variable(n, N)
    opti.subject_to(Q[:, 0] == problem.q0)
    opti.subject_to(V[:, 0] == 0)
    opti.subject_to(V[:, N] == 0)  # at rest at T
    weights = problem.criterion.weights if problem.criterion.weights is not None else np.ones(n)
    lower, upper = robot.position_limits()
    speed, effort = robot.velocity_limits(), robot.effort_limits()
    objective = 0
    for k in range(N + 1):
        q, v = Q[:, k], V[:, k]
        if k > 0:
            opti.subject_to(dyn.tip(q) == refs[k].position)
            opti.subject_to(dyn.jacobian(q) @ v == refs[k].velocity)
        opti.subject_to(opti.bounded(lower, q, upper))
        opti.subject_to(opti.bounded(-speed, v, speed))
        for j, name in zip(ind, rmap.independent_joints):
            g = grid.joints[name]
            opti.subject_to(opti.bounded(g.position.lower, q[j], g.position.upper))
        if k == N:
            break
        a = A[:, k]
        opti.subject_to(dyn.jacobian(q) @ a + dyn.drift(q, v) == refs[k].acceleration)
        for j in ind:
            opti.subject_to(Q[j, k + 1] == q[j] + v[j] * dt + 0.5 * a[j] * dt * dt)
            opti.subject_to(V[j, k + 1] == v[j] + a[j] * dt)
        tau = dyn.torque(q, v, a)
        for j, name in zip(ind, rmap.independent_joints):
            control = tau[j] if problem.control_type == "torque" else a[j]
            opti.subject_to(opti.bounded(grid.joints[name].control.lower, control, grid.joints[name].control.upper))
        if problem.effort_limits:
            opti.subject_to(opti.bounded(-effort, tau, effort))
        y = tau - dyn.constant_inertia * a if problem.criterion.name == "disturbance" else tau
        objective += ca.dot(weights * y, y) * dt
    if problem.terminal_position is not None:
        window = problem.terminal_window(grid)
        for j, target in zip(ind, problem.terminal_position):
            opti.subject_to(opti.bounded(target - window, Q[j, N], target + window))
    opti.minimize(objective)
    opti.set_initial(Q, start.q.T)
    opti.set_initial(A, start.qdd[:-1].T)
    opti.set_initial(V, start.qd.T)
    options = {"ipopt.max_iter": max_iter, "ipopt.tol": 1e-10, "ipopt.acceptable_tol": 1e-8}
    if not verbose:
        options.update({"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"})
    opti.solver("ipopt", options)
    began = time.perf_counter()
    try:
        sol = opti.solve()
        status = "solved"
    except RuntimeError:
        sol = opti.debug
        status = "failed: " + str(sol.stats().get("return_status"))
    seconds = time.perf_counter() - began
    q_opt, v_opt, a_opt = np.array(sol.value(Q)).T, np.array(sol.value(V)).T, np.array(sol.value(A)).T
    a_opt = np.vstack([a_opt, np.zeros((1, n))])
    result = evaluate_motion(problem, times, q_opt[:, ind], v_opt[:, ind], a_opt[:, ind],
                             problem_meta(problem, "ipopt:" + (preset if isinstance(preset, str) else "grid")))
    return Reference(status, float(sol.value(objective)), seconds, int(sol.stats()["iter_count"]), result)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", help="a planar problem file or shipped name (planar3, planar4)")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--criterion", default=None, choices=("disturbance", "torque"))
    parser.add_argument("--start", default="both", choices=("held", "dp", "both"))
    parser.add_argument("--verbose", action="store_true", help="print IPOPT's log")
    args = parser.parse_args(argv)
    problem = load_problem(args.problem)
    if args.criterion:
        problem = problem.with_criterion(args.criterion)
    grid = problem.grid(args.preset)
    N, dt = grid.stages(problem.task.duration)
    print(f"{problem.name}, preset {args.preset} ({N + 1} samples, dt {dt:g} s), criterion {problem.criterion.name}")
    dp = solve(problem, args.preset, progress=False)
    print(f"  DP + polish (jdt_pin.solve): {dp.objective:.8g} [{dp.status.value}]")
    starts = {"held": None, "dp": dp}
    for name in ("held", "dp") if args.start == "both" else (args.start,):
        ref = ipopt_reference(problem, args.preset, starts[name], verbose=args.verbose)
        print(f"  IPOPT from {name:4s}: {ref.result.objective:.8g} [{ref.result.status.value}] (IPOPT's own "
              f"objective {ref.objective:.8g}, {ref.status}, {ref.iterations} iterations, {ref.seconds:.2f} s); "
              f"DP + polish / IPOPT - 1 = {dp.objective / ref.result.objective - 1:+.3%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
