"""Shared fixtures and helpers: the paper's arm, its task, its problem and one coarse solve for the whole session."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ROOT / "robots"
sys.path.insert(0, str(Path(__file__).parent))

import jdt_pin  # noqa: E402
from jdt_pin.problem.file import problem_from_dict, tomllib  # noqa: E402
from jdt_pin.problem.paper import paper_task  # noqa: E402

PLANAR3_URDF = ROBOTS / "planar3" / "planar3.urdf"
PLANAR3_TOML = ROBOTS / "planar3.toml"
LENGTHS = (1.0, 0.8, 0.5)
MASSES = (10.0, 8.0, 5.0)


# ------------------------------------------------------------------ helpers
def planar_arm_problem(folder: Path, lengths, masses, q0, end, duration: float, criterion: str, limits=None,
                       independent=("joint3", "joint4"), gravity: bool = False):
    """A random planar arm of ``scripts/bench_local.py`` as a problem (default: a 4R arm of ``--family r2``).

    Horizontal plane (``gravity``: vertical, g = 9.81 m/s² along -y), torque control, no effort limits, free
    end; ``end`` (2,) [m], ``duration`` [s]; ``limits``: optional (lower, upper) [rad] or None per joint
    (``--family r2-stops``: an elbow stop).
    """
    sys.path.insert(0, str(ROOT / "scripts"))
    from make_planar_arm_urdf import planar_arm_urdf

    (folder / "arm.urdf").write_text(planar_arm_urdf("arm", list(lengths), list(masses), limits=limits))
    spec = {
        "name": "r2arm", "robot": {"urdf": "arm.urdf", "ee_frame": "tool",
                                   "gravity": [0.0, -9.81, 0.0] if gravity else False},
        "initial": {"unit": "rad", "joints": {f"joint{i + 1}": float(v) for i, v in enumerate(q0)}},
        "task": {"kind": "planar", "waypoints": ["initial", list(end)], "duration": duration, "scaling": "quintic"},
        "redundancy": {"independent_joints": list(independent)},
        "optimisation": {"criterion": criterion, "control": "torque", "effort_limits": False,
                         "terminal_position": "free"},
    }
    return problem_from_dict(spec, base_dir=folder)


def fold_start_arm(folder: Path, criterion: str):
    """A 4R arm with an elbow stop whose start lies next to the inverse kinematics' fold in (q3, q4).

    ``scripts/bench_local.py --family r2-stops`` seed 1, case 1: the knots around its start have no solution.
    """
    lengths = [0.5291309002977842, 0.7835988280399527, 0.8830328998870058, 0.9782025237069826]
    masses = [3.505248304211775, 6.822123881993365, 10.947158621961735, 6.227169069454373]
    q0 = [0.5623580414487663, 1.61222779687529, 1.173448134974703, 0.915110922758819]
    end, duration = [-1.5317924022392804, -1.1296156772332608], 1.7469122519966918
    limits = [None, (1.293246847261601, 3.141592653589793), None, None]
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, limits)


def stop_bound_arm(folder: Path, criterion: str):
    """A 3R arm whose optimum presses against an elbow stop (``bench_local.py --family stops`` seed 8, case 0)."""
    lengths = [0.6357051842330175, 1.0696793691085147, 0.7960889317009584]
    masses = [4.559205051582261, 7.909028517654116, 8.042722960584559]
    q0 = [0.9227361978659552, -2.0404414848073436, -0.9794228865064883]
    end, duration = [-0.05708469214788964, -1.031420617653815], 1.0899660651294862
    limits = [None, (-2.153985362884299, 3.141592653589793), None]
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, limits, independent=("joint3",))


def fold_landing_arm(folder: Path, criterion: str):
    """A 3R arm whose DP motion, with every landing cell open, lands next to a fold of the inverse kinematics.

    ``scripts/bench_local.py`` seed 5, case 3 (wrist independent): on its ``auto`` grid the DP predicts
    P2 211.6, its motion costs 9617 (one sample 0.003 rad from the fold), a local optimiser's best is 218.555.
    """
    lengths = [0.9881194376511607, 0.5039988829495428, 0.5273458732790701]
    masses = [3.4903831081554952, 4.136351343492326, 4.032146070945319]
    q0 = [-2.8339328297621593, 1.4817052649205347, 1.0810104520049886]
    end, duration = [0.1797570382435738, -1.5851818138336005], 1.5205126745691961
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, independent=("joint3",))


def limit_riding_arm(folder: Path, criterion: str):
    """A 3R arm, shoulder independent, whose optimum rides the shoulder's limit -π and leaves it again.

    ``scripts/bench_local.py --independent 1 --seed 41``, case 3: on its ``auto`` grid (range to 0.03 rad past
    the limit) the DP predicts P2 1014.6, its motion costs 1674.8 and ends on the limit; with the landings
    towards a fold closed 1729.3; a local optimiser's best (a quintic move of -0.5 rad, polished) 1167.45.
    """
    lengths = [0.7897719136641617, 0.9129579555941013, 1.0956368129318494]
    masses = [9.699673347675311, 4.547023013985812, 5.320773407614692]
    q0 = [-2.5658033259321753, 0.8849752272111733, 1.048038636360257]
    end, duration = [-0.8010784114114233, -0.45401847558503006], 1.7321688928344885
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, independent=("joint1",))


def start_on_fold_arm(folder: Path, criterion: str):
    """A 3R arm, shoulder independent, whose start lies on a fold: the shoulder cannot move one way at t = 0.

    ``scripts/bench_local.py --independent 1 --seed 43``, case 0: the start is half-way between two knots, and
    the nearer one (by rounding) lies past the fold; a local optimiser's best (the minimum-velocity start,
    polished): P1 192.077, P2 199.203.
    """
    lengths = [0.5236352580209873, 0.5829924214646428, 1.032839186583793]
    masses = [3.26137468993306, 5.41842855118565, 5.00019289796472]
    q0 = [0.3207257631969984, 1.2117466827895678, 0.1551663740517022]
    end, duration = [-0.2590525931995671, 1.063897860115394], 0.9559476658585826
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, independent=("joint1",))


#: Random 3R arms of ``scripts/bench_local.py`` that tests solve, by name: link lengths [m], masses [kg], start
#: configuration [rad], end point [m], duration [s], the independent joint, and whether they move in a vertical
#: plane (g = 9.81 m/s² along -y).
DRAWN_ARMS = {
    # ``--independent 1 --seed 43``, case 3: at t = 0.54 s the knots the inverse kinematics reaches have a hole;
    # beyond it the sweeps continue the elbow to -5.15 rad, where a motion round the other side holds it at
    # +1.14 rad (the same configuration, within its limits ±π). Unwound, the DP reported every configuration past
    # the stop; a local optimiser's best (a quintic shoulder move of -1 rad, polished): P1 63883.3, P2 69295.7.
    "wound_elbow": ([0.9369349956952779, 0.7812331130532477, 0.7796547337948507],
                    [6.863435379221745, 10.817298989466321, 8.415268388187773],
                    [2.044956531431583, -1.3656377792431371, 0.5566202753963221],
                    [-0.1330080801480012, 0.5043446733836505], 0.8370105245286044, "joint1", False),
    # ``--preset scaled --seed 53``, case 4: the reachable wrist angles drift past +π/2 (the wrist's limit is π);
    # on the shipped planar3 range ±π/2 no configuration reaches the path after t = 0.85 s, and the DP reported
    # the problem infeasible; on its ``auto`` grid (the limits) P1 21.06.
    "drifting": ([0.5481229422197169, 0.9032243171254576, 0.761236431032742],
                 [4.57219652447337, 4.947015323994435, 11.671238596337957],
                 [0.2708633506532454, 2.0000871977301555, 0.9855026140691594],
                 [-0.0467514595407762, 0.4673562948659251], 1.4673919330108232, "joint3", False),
    # ``--gravity --preset scaled --seed 53``, case 3: on the planar3 preset scaled to its duration the DP's motion
    # changes IK branch at t = 1.47 s (on the widened range too), and the held seed breaks the limits; a local
    # optimiser's best (a quintic wrist move of +0.5 rad, polished): P1 26385.1.
    # ``--independent 1 --preset scaled --seed 79``, case 0: the shoulder starts at 2.79 rad, outside planar3's
    # range ±π/2; on that range the DP reported the problem infeasible at t = 0, where a local start finds
    # P2 103.44 (the range widened to the shoulder's reach: 103.21).
    "shoulder_outside_range": ([0.5289215254938444, 1.1674526049680953, 0.5398990939941973],
                               [10.762336292039844, 10.376663346296802, 4.746881696104503],
                               [2.7882083475422705, -1.751261155385789, -1.2730438284477958],
                               [0.4015643987281165, 1.5227500406832897], 1.247144254730092, "joint1", False),
    "fold_crossing": ([0.7202181725365501, 0.948939698639554, 0.5710348564327726],
                      [10.53951165537185, 6.871052241533666, 9.982102578189442],
                      [2.761566408078953, 1.5835960416244994, 0.5628591465996922],
                      [-0.48678953411090087, -0.48272257333970015], 1.7119203885842165, "joint3", True),
}


def drawn_arm(folder: Path, name: str, criterion: str):
    """The arm ``name`` of :data:`DRAWN_ARMS` as a problem with ``criterion``."""
    lengths, masses, q0, end, duration, independent, gravity = DRAWN_ARMS[name]
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, independent=(independent,),
                              gravity=gravity)


def curved_values_arm(folder: Path, criterion: str):
    """A 3R arm whose DP values curve within a position cell: its prediction is twice its motion's objective.

    ``scripts/bench_local.py`` seed 5, case 5 (wrist independent): on its ``auto`` grid the DP predicts
    P1 14683, its motion costs 7423 and the polish ends at 2965; a local optimiser's best is 2917.
    """
    lengths = [0.5422992559140749, 0.6502560207422169, 0.792357556779046]
    masses = [8.015702312396176, 11.810306173910444, 10.904772096978109]
    q0 = [-1.6194653646085135, -2.0587752948782274, -1.1155134258414445]
    end, duration = [0.6430872797201793, 0.4366855525045654], 0.9838957575405531
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, independent=("joint3",))


def other_basin_arm(folder: Path, criterion: str):
    """A 3R arm whose DP's own motion ends in a worse basin than the one its cost-to-come ranks lowest.

    ``scripts/bench_local.py`` seed 9, case 2 (wrist independent): on its ``auto`` grid the DP's own motion
    ends at 1.22 rad and polishes to P1 2550; the lowest valley of the cost-to-come at rest is at -1.92 rad
    (the elbow at its limit, next to a fold), whose motion polishes to 1581.8, a local optimiser's best.
    """
    lengths = [1.1276812315096212, 0.7317215119741971, 1.0130507527105834]
    masses = [10.452958269132012, 6.988076049640224, 3.2908454350189045]
    q0 = [1.4543041230540723, 1.9096389130164018, -0.5277056113912674]
    end, duration = [-0.23512715025832143, 1.188329707803265], 0.5225292743047272
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, independent=("joint3",))


def coarse_basin_arm(folder: Path, criterion: str):
    """A 3R arm whose best motion the ``auto`` lattice does not resolve: the polish gains 14 % in a worse basin.

    ``scripts/bench_local.py`` seed 17, case 1 (wrist independent): P2 of the DP's motion 790.4, polished
    681.2; the best motion stretches the elbow to 0.19 rad of its fold. With the position step halved the
    DP's motion costs 657.2 and polishes to 598.244, a local optimiser's best (from the minimum-velocity
    scheme's motion).
    """
    lengths = [0.780816238149959, 0.6422130895232815, 0.750827876960752]
    masses = [10.62035036237367, 5.488155545829247, 11.910656220413976]
    q0 = [0.4132378060641648, 1.5856551490921258, 0.4486342305077733]
    end, duration = [0.3508612999354538, 0.36654305221960626], 1.2187862355096568
    return planar_arm_problem(folder, lengths, masses, q0, end, duration, criterion, independent=("joint3",))


def planar3_spec(**grid):
    """The paper's problem file as plain data; with ``grid`` given, its only preset is ``test``."""
    spec = tomllib.loads(PLANAR3_TOML.read_text())
    spec["grid"] = {"test": grid} if grid else spec["grid"]
    return spec


def coarse_grid(dt=0.0505, dx=0.02, dw=0.1, du=0.5, control=(-10.0, 10.0)):
    """A coarse grid of the paper's problem (21 stages), for tests."""
    return {"dt": dt, "joint3": {"position": [-1.5707963, 1.5707963, dx], "velocity": [-3.14159, 3.14159, dw],
                                 "control": [control[0], control[1], du]}}


def coarse_problem_from(**grid_changes):
    """The paper's problem on :func:`coarse_grid` (with ``grid_changes``), preset ``test``."""
    return problem_from_dict(planar3_spec(**coarse_grid(**grid_changes)), base_dir=ROBOTS)


def write_toml(tmp_path, text, name="p.toml"):
    """Write a problem file into ``tmp_path``."""
    path = tmp_path / name
    path.write_text(text)
    return path


TINY_GRID = "joint3 = { position = [-1.5, 1.5, 0.02], velocity = [-3.0, 3.0, 0.1], control = [-10.0, 10.0, 0.5] }"


def base_toml(grid_line=TINY_GRID, extra=""):
    """A small problem file of the paper's arm with one preset ``tiny``."""
    return f"""
name = "t"
[robot]
urdf = "{PLANAR3_URDF}"
ee_frame = "tool"
gravity = false
[initial]
unit = "deg"
joints = {{ joint1 = 0.0, joint2 = 30.0, joint3 = 30.0 }}
[task]
waypoints = ["initial", [1.36, 1.32]]
duration = 1.01
[redundancy]
independent_joints = ["joint3"]
{extra}
[grid.tiny]
dt = 0.0505
{grid_line}
"""


INERTIAL = (
    '<inertial><origin xyz="0.1 0 0"/><mass value="{mass}"/>'
    '<inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial>'
)


def write_urdf(path: Path, joints, mass=1.0, inertia=0.01, root_joint=None, inertials=None) -> Path:
    """A serial chain: ``joints`` is a list of (type, axis, origin xyz) tuples; a 'tip' link ends it."""
    links = ['<link name="base"/>']
    body = []
    parent = "base"
    if root_joint:
        links.append('<link name="world"/>')
        body.append(f'<joint name="root" type="{root_joint}"><parent link="world"/><child link="base"/></joint>')
    for k, (jtype, axis, xyz) in enumerate(joints):
        inertial = INERTIAL.format(mass=mass, i=inertia)
        if inertials is not None:
            inertial = inertials[k]
        links.append(f'<link name="link{k}">{inertial}</link>')
        limit = '<limit lower="-0.4" upper="0.6" velocity="1" effort="10"/>' if jtype == "prismatic" else (
            '<limit lower="-3" upper="3" velocity="5" effort="50"/>' if jtype == "revolute" else ""
        )
        body.append(
            f'<joint name="j{k}" type="{jtype}"><parent link="{parent}"/><child link="link{k}"/>'
            f'<origin xyz="{xyz}"/><axis xyz="{axis}"/>{limit}</joint>'
        )
        parent = f"link{k}"
    links.append('<link name="tip"/>')
    body.append(f'<joint name="tip_joint" type="fixed"><parent link="{parent}"/><child link="tip"/>'
                '<origin xyz="0.2 0 0"/></joint>')
    path.write_text('<?xml version="1.0"?>\n<robot name="chain">' + "".join(links + body) + "</robot>\n")
    return path


# ----------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def planar3():
    return jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=False)


@pytest.fixture(scope="session")
def paper(planar3):
    """(task, redundancy map, initial configuration) of the paper's problem."""
    task, q0 = paper_task(planar3)
    return task, jdt_pin.RedundancyMap(task, ["joint3"]), q0


@pytest.fixture(scope="session")
def coarse_problem():
    """The paper's problem on the coarse grid (preset ``test``), minimising P1."""
    return coarse_problem_from()


@pytest.fixture(scope="session")
def coarse_results(coarse_problem):
    """The coarse solves of the paper's problem for both criteria (results are immutable: share them)."""
    out = {c: jdt_pin.solve(coarse_problem.with_criterion(c), "test") for c in ("disturbance", "torque")}
    for result in out.values():
        assert result.ok, result.reason
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)
