"""Clearance: coal's distances against closed forms, the problem file's obstacles, the DP's node rule, the audit."""

from __future__ import annotations

from dataclasses import replace as dataclass_replace

import numpy as np
import pytest
from conftest import ROBOTS, base_toml, planar3_spec, write_toml

import jdt_pin
from jdt_pin.dp.discretisation import discretise
from jdt_pin.dp.stage import build_stage
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.errors import ProblemError
from jdt_pin.model.clearance import ClearanceSpec, Obstacle, build_clearance
from jdt_pin.problem.file import problem_from_dict

LINK_RADIUS = 0.02  # the paper arm's link cylinders (robots/planar3/planar3.urdf)


@pytest.fixture(scope="module")
def arm():
    return jdt_pin.load_problem(ROBOTS / "planar3.toml").robot


class _Recorder:
    """A stand-in for a meshcat visualizer: what each path was given (``drawn[path]``: geometry, transform)."""

    def __init__(self):
        self.drawn = {}

    def __getitem__(self, path):
        drawn = self.drawn

        class Node:
            def set_object(self, geometry, material=None):
                drawn.setdefault(path, {})["geometry"] = geometry

            def set_transform(self, matrix):
                drawn.setdefault(path, {})["transform"] = np.asarray(matrix)

        return Node()


def _link1(clearance, qs):
    """Distance of link 1's cylinder (link1_0) to the one obstacle, at ``qs``."""
    return clearance.distances(qs)[..., clearance.pairs.index("link1_0 | o")]


def test_sphere_and_box_distances_match_closed_forms(arm):
    # all joints at 0: link 1 is the segment (0, 0, 0) - (1, 0, 0), a cylinder of radius 0.02 about it
    q = arm.configuration(np.zeros(3))
    for centre, radius in (((0.5, -0.5, 0.0), 0.05), ((0.3, 0.0, 0.4), 0.1), ((0.7, -0.3, 0.2), 0.02)):
        c = build_clearance(arm, ClearanceSpec((Obstacle("o", "sphere", centre, radius=radius),)))
        expected = np.hypot(centre[1], centre[2]) - LINK_RADIUS - radius  # to the cylinder's side
        assert _link1(c, q) == pytest.approx(expected, abs=1e-6)
    # a box face parallel to the link: the gap between them; rotating the box about its own centre in its
    # face's plane changes nothing
    for rpy in ((0.0, 0.0, 0.0), (0.0, 0.4, 0.0)):
        box = Obstacle("o", "box", (0.5, -0.35, 0.0), rpy=rpy, size=(0.2, 0.3, 0.2))
        c = build_clearance(arm, ClearanceSpec((box,)))
        assert _link1(c, q) == pytest.approx(0.35 - 0.15 - LINK_RADIUS, abs=1e-6)
    # rotating the arm moves link 1 away from the box by the closed-form amount
    c = build_clearance(arm, ClearanceSpec((Obstacle("o", "box", (0.5, -0.35, 0.0), size=(0.2, 0.3, 0.2)),)))
    turned = arm.configuration(np.array([0.3, 0.0, 0.0]))
    # the box's nearest corner (0.4, -0.2) against the line at angle 0.3 through the origin
    corner = np.array([0.4, -0.2])
    direction = np.array([np.cos(0.3), np.sin(0.3)])
    gap = abs(direction[0] * corner[1] - direction[1] * corner[0]) - LINK_RADIUS
    assert _link1(c, turned) == pytest.approx(gap, abs=1e-6)


def test_nearest_points_are_the_closest_pair_in_closed_form(arm):
    # all joints at 0: link 1's cylinder axis is the x axis; a sphere at (0.5, -0.5, 0) of radius 0.05
    q = arm.configuration(np.zeros(3))
    c = build_clearance(arm, ClearanceSpec((Obstacle("o", "sphere", (0.5, -0.5, 0.0), radius=0.05),)))
    link, other = c.nearest_points(q, c.pairs.index("link1_0 | o"))
    assert np.allclose(link, [0.5, -LINK_RADIUS, 0.0], atol=1e-6)  # the cylinder's side, facing the sphere
    assert np.allclose(other, [0.5, -0.45, 0.0], atol=1e-6)  # the sphere's surface, facing the link
    assert np.linalg.norm(other - link) == pytest.approx(_link1(c, q), abs=1e-9)


def test_the_viewer_marks_the_closest_approach():
    """The mark's two points are the report's (moved with the robot), and the legend says distance, pair and time."""
    from jdt_pin.results.meta import ClearanceReport
    from jdt_pin.viz import viewer

    recorder = _Recorder()
    drawn = recorder.drawn

    offset = np.array([0.0, 2.0, -0.5])
    report = ClearanceReport(0.004, 0.024, "link3_1 | pillar", 0.8, points=[[1.0, 0.5, 0.0], [1.0, 0.524, 0.0]])
    note = viewer._draw_closest(recorder, "jdt/closest_a", report, offset, 2.0)
    assert np.allclose(drawn["jdt/closest_a/link"]["transform"][:3, 3], [1.0, 2.5, -0.5])
    assert np.allclose(drawn["jdt/closest_a/other"]["transform"][:3, 3], [1.0, 2.524, -0.5])
    assert "24.0 mm" in note and "4.0 mm outside the margin" in note and "link3_1 | pillar" in note and "0.8 s" in note
    # a closer approach between the samples is the one marked
    finer = dataclass_replace(report, between_min_slack=-0.001, between_time=0.805, between_pair="link3_1 | pillar",
                              between_min_distance=0.019, between_points=[[1.0, 0.6, 0.0], [1.0, 0.619, 0.0]])
    note = viewer._draw_closest(recorder, "jdt/closest_b", finer, offset, 2.0)
    assert np.allclose(drawn["jdt/closest_b/link"]["transform"][:3, 3], [1.0, 2.6, -0.5])
    assert "19.0 mm" in note and "1.0 mm inside the margin" in note and "0.805 s" in note
    assert viewer._draw_closest(recorder, "jdt/closest_c", None, offset, 2.0) is None


def test_distances_are_signed_inside_an_obstacle(arm):
    q = arm.configuration(np.zeros(3))
    c = build_clearance(arm, ClearanceSpec((Obstacle("o", "sphere", (0.5, 0.05, 0.0), radius=0.1),)))
    assert _link1(c, q) == pytest.approx(0.05 - LINK_RADIUS - 0.1, abs=1e-4)  # overlapping by 0.07 m
    assert c.slack(q).shape == (c.count,) and c.slack(np.stack([q, q])).shape == (2, c.count)


def test_margins_per_obstacle_and_self_pairs(arm):
    spec = ClearanceSpec((Obstacle("a", "sphere", (3.0, 0.0, 0.0), radius=0.1),
                          Obstacle("b", "capsule", (0.0, 3.0, 0.0), radius=0.1, length=0.5, margin=0.2)),
                         margin=0.05, self_pairs=(("link1", "link3"),), self_margin=0.01)
    c = build_clearance(arm, spec)
    margins = dict(zip(c.pairs, c.margins))
    assert margins["link1_0 | a"] == 0.05 and margins["link1_0 | b"] == 0.2
    assert margins["link1_0 | link3_0"] == 0.01
    folded = arm.configuration(np.array([0.0, 2.6, 2.6]))  # link 3 folded back over link 1
    assert c.distances(folded)[c.pairs.index("link1_0 | link3_0")] < c.distances(
        arm.configuration(np.zeros(3)))[c.pairs.index("link1_0 | link3_0")]
    assert ClearanceSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ProblemError, match="link 'nope' has no geometry"):
        build_clearance(arm, ClearanceSpec((Obstacle("a", "sphere", radius=0.1),), links=("nope",)))


@pytest.mark.parametrize("extra, message", [
    ('[[obstacles]]\nshape = "sphere"\nposition = [2.0, 0.0, 0.0]\n', "a sphere needs 'radius'"),
    ('[[obstacles]]\nshape = "cone"\nradius = 0.1\n', r"\[\[obstacles\]\]\[0\].shape must be one of"),
    ('[[obstacles]]\nshape = "sphere"\nradius = 0.1\ncolour = 3\n', "unknown key"),
    ('[[obstacles]]\nshape = "sphere"\nradius = -0.1\n', "radius must be a positive"),
    ('[clearance]\nmargin = -1.0\n', r"\[clearance\].margin must be a non-negative"),
    ('[clearance]\nself_pairs = [["link1"]]\n', "self_pairs"),
    # the initial configuration (hand at (1.94, 0.83)) inside a sphere
    ('[[obstacles]]\nshape = "sphere"\nposition = [1.94, 0.83, 0.0]\nradius = 0.1\n',
     "initial configuration does not keep its clearance"),
])
def test_problem_file_obstacles_are_checked(tmp_path, extra, message):
    path = write_toml(tmp_path, base_toml(extra="\n" + extra))
    with pytest.raises(ProblemError, match=message):
        jdt_pin.load_problem(path)


def test_problem_file_obstacles_reach_the_problem_and_the_result(tmp_path):
    extra = ('\n[[obstacles]]\nname = "ball"\nshape = "sphere"\nposition = [0.5, -0.5, 0.0]\nradius = 0.05\n'
             "\n[clearance]\nmargin = 0.03\n")
    problem = jdt_pin.load_problem(write_toml(tmp_path, base_toml(extra=extra)))
    assert problem.clearance is not None and problem.clearance.spec.obstacles[0].name == "ball"
    assert np.all(problem.clearance.margins == 0.03)
    result = jdt_pin.solve(problem, "tiny", polish=False)
    assert result.ok and result.meta.clearance is not None
    q = result.q[np.searchsorted(result.t, result.meta.clearance.time)]
    assert result.meta.clearance.min_slack == pytest.approx(problem.clearance.slack(q).min())
    saved = result.save(tmp_path / "r.npz")
    back = jdt_pin.load_result(saved)
    assert back.meta.obstacles == problem.clearance.spec.to_dict()
    assert back.meta.clearance == result.meta.clearance
    from jdt_pin.viz.plots import write_figures

    written = write_figures([back], tmp_path / "figures")
    assert tmp_path / "figures" / "clearance.png" in written and (tmp_path / "figures" / "clearance.png").stat().st_size


def _pillar_problem(position, radius, margin=0.02):
    spec = planar3_spec()
    spec.pop("grid")
    spec["obstacles"] = [{"name": "pillar", "shape": "cylinder", "position": [*position, 0.0], "radius": radius,
                          "length": 0.5}]
    spec["clearance"] = {"margin": margin}
    return problem_from_dict(spec, base_dir=ROBOTS)


def test_nodes_inside_an_obstacle_are_infeasible():
    problem = _pillar_problem((1.33, 0.70), 0.08)
    grid = problem.grid("auto")
    lattice = discretise(problem, grid)
    (x,) = lattice.position_axes
    table = DynamicsTable(problem.redundancy, problem.q0, [[x[0], x[-1]]], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt, clearance=problem.clearance)
    checked = 0
    for t in (0.3, 0.5, 0.7):
        nodes = table.nodes(t, lattice.positions)
        stage = build_stage(problem, nodes, lattice.velocities)
        sols = problem.redundancy.trace(np.full(len(x), t), lattice.positions, problem.q0, max_jump=10.0)
        for k, sol in enumerate(sols):
            if not (sol.ok and nodes.ok[k]):
                continue
            exact = problem.clearance.slack(sol.q).min()
            if exact < -0.01:  # well inside the margin: never feasible
                assert not stage.ok[k].any(), (t, x[k], exact)
                checked += 1
            elif exact > 0.01 and stage.ok[k].any():
                checked += 1
    assert checked > 50


def test_a_motion_passing_at_the_margin_is_found():
    """The post beside link 1 (robots/planar3_post.toml): DP and DP + polish keep the margin, samples and between."""
    from jdt_pin.analysis.motion import annotate

    problem = jdt_pin.load_problem(ROBOTS / "planar3_post.toml")
    free = jdt_pin.solve(dataclass_replace(problem, clearance=None), "auto", progress=False)
    dp = annotate(problem, jdt_pin.solve(problem, "auto", progress=False, polish=False))
    polished = annotate(problem, jdt_pin.solve(problem, "auto", progress=False))
    assert free.ok and dp.ok and polished.ok
    # the free optimum breaks the margin; both motions keep it at every sample and on a 10x finer time grid
    assert problem.clearance.slack(free.q).min() < -0.01
    for result in (dp, polished):
        report = result.meta.clearance
        assert report.min_slack >= -1e-4 and report.between_min_slack >= -1e-4 and report.between_factor == 10
    assert polished.meta.polish.accepted and polished.meta.objective < dp.meta.objective
    assert polished.meta.clearance.min_slack < 1e-3  # the polished motion passes at the margin
    assert polished.meta.objective > free.meta.objective


def test_the_viewer_draws_each_obstacle_where_it_stands():
    from jdt_pin.viz import viewer

    recorder = _Recorder()
    drawn = recorder.drawn

    spec = ClearanceSpec((Obstacle("ball", "sphere", (0.5, -0.5, 0.0), radius=0.05),
                          Obstacle("post", "cylinder", (1.0, 0.2, 0.0), rpy=(0.0, 0.0, 0.3), radius=0.03,
                                   length=0.5),
                          Obstacle("crate", "box", (0.0, 1.0, 0.1), size=(0.2, 0.3, 0.4))))
    offset = np.array([0.0, 2.0, -0.5])
    viewer._draw_obstacles(recorder, "jdt/obstacles_a", spec.to_dict(), offset)
    assert set(drawn) == {"jdt/obstacles_a/ball", "jdt/obstacles_a/post", "jdt/obstacles_a/crate"}
    for obstacle in spec.obstacles:
        T = drawn[f"jdt/obstacles_a/{obstacle.name}"]["transform"]
        assert np.allclose(T[:3, 3], np.array(obstacle.position) + offset)
    post = drawn["jdt/obstacles_a/post"]["transform"]
    assert np.allclose(post[:3, :3] @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])  # meshcat's cylinder axis (y) on world z


def test_the_dp_passes_the_pillar_that_the_held_wrist_runs_into(tmp_path):
    """robots/planar3_pillar.toml: the natural start collides; DP + polish keeps the margin without a start."""
    from jdt_pin.analysis.motion import annotate

    problem = jdt_pin.load_problem(ROBOTS / "planar3_pillar.toml")
    times = np.linspace(0.0, problem.task.duration, 51)
    x0 = problem.redundancy.independent_coordinates(problem.q0)
    held = problem.redundancy.trace(times, np.tile(x0, (len(times), 1)), problem.q0, max_jump=0.5)
    assert all(s.ok for s in held)
    assert problem.clearance.slack(np.array([s.q for s in held])).min() < -0.05  # deep into the pillar
    result = annotate(problem, jdt_pin.solve(problem, "auto", progress=False))
    assert result.ok and result.meta.polish.accepted
    report = result.meta.clearance
    assert report.min_slack >= -1e-4 and report.between_min_slack >= -1e-4
    assert report.min_slack < 1e-3  # it passes the pillar at the margin
    # the DP's own motion keeps the margin too, at the samples and on a 10x finer time grid. (Interpolating
    # the policy alone once ran 30 mm into the margin at t = 0.79 s, and the forward pass's guard took the
    # DP's own minimiser there; with the viability margins' landing rule the interpolated policy keeps it.)
    dp = annotate(problem, jdt_pin.solve(problem, "auto", progress=False, polish=False))
    assert dp.ok, dp.meta.reason
    assert dp.meta.clearance.min_slack >= -1e-4 and dp.meta.clearance.between_min_slack >= -1e-4
    assert dp.meta.guarded_steps == 0 and "steps guarded" not in dp.summary()
    assert "2 steps guarded" in dp.with_meta(guarded_steps=2).summary()  # a result says when the guard acted
    # the viewer's page marks the closest approach and names it in the legend
    from jdt_pin.viz import viewer

    page = viewer.write_html([result], tmp_path / "pillar.html").read_text()
    legend = page[page.index('id="jdt-legend"'):]
    _, distance, when, pair, _ = result.meta.clearance.closest()
    assert f"closest approach {distance * 1e3:.1f} mm" in legend and f"{pair}, at t = {when:.3g} s" in legend


CELL_URDF = """<?xml version="1.0"?>
<robot name="cell">
  <link name="floor"/>
  <link name="crate"><collision><origin xyz="0.5 -0.5 0"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <link name="shelf"><visual><geometry><box size="0.2 0.3 0.2"/></geometry></visual></link>
  <joint name="crate_joint" type="fixed"><parent link="floor"/><child link="crate"/></joint>
  <joint name="shelf_joint" type="fixed"><parent link="floor"/><child link="shelf"/>
    <origin xyz="0.5 -0.35 0"/></joint>
</robot>
"""


def test_a_whole_cell_from_a_urdf(arm, tmp_path):
    """A cell URDF's shapes become obstacles where the URDF places them (moved by the obstacle's own placement)."""
    from jdt_pin.viz import viewer

    (tmp_path / "cell.urdf").write_text(CELL_URDF)
    cell = Obstacle("cell", "urdf", position=(0.0, -0.1, 0.0), urdf=str(tmp_path / "cell.urdf"))
    names = [name for name, _, _ in cell.parts()]
    assert sorted(names) == ["cell/crate_0", "cell/shelf_0"]
    c = build_clearance(arm, ClearanceSpec((cell,)))
    d = dict(zip(c.pairs, c.distances(arm.configuration(np.zeros(3)))))
    assert d["link1_0 | cell/crate_0"] == pytest.approx(0.6 - LINK_RADIUS - 0.05, abs=1e-6)  # sphere at y = -0.6
    assert d["link1_0 | cell/shelf_0"] == pytest.approx(0.45 - 0.15 - LINK_RADIUS, abs=1e-6)  # box face at y = -0.3
    recorder = _Recorder()
    drawn = recorder.drawn
    viewer._draw_obstacles(recorder, "jdt/obstacles_a", ClearanceSpec((cell,)).to_dict(), np.zeros(3))
    assert sorted(drawn) == ["jdt/obstacles_a/cell/crate_0", "jdt/obstacles_a/cell/shelf_0"]
    path = write_toml(tmp_path, base_toml(extra='\n[[obstacles]]\nshape = "urdf"\nurdf = "cell.urdf"\n'
                                                "position = [0.0, -0.1, 0.0]\n"))
    problem = jdt_pin.load_problem(path)
    assert problem.clearance.count == 2 * 6  # two shapes, six moving link geometries


def test_check_warns_where_the_pillars_boundary_outruns_the_grid():
    """planar3_pillar: the band the pillar blocks moves faster than a position step per time step near t = 0.8 s."""
    from jdt_pin.analysis.check import boundary_speed

    problem = jdt_pin.load_problem(ROBOTS / "planar3_pillar.toml")
    speed, when, resolved = boundary_speed(problem, "default")
    assert speed > resolved and 0.6 <= when <= 0.95
    free = dataclass_replace(problem, clearance=None)
    assert boundary_speed(free, "default")[0] < speed  # without the pillar nothing moves that fast


def test_jdt_study_against_local_prints_every_method_and_draws_the_plane(tmp_path, capsys):
    """`jdt study PROBLEM --against-local 1 --figure F` on a small problem with an obstacle."""
    from jdt_pin.app.cli import main

    extra = '\n[[obstacles]]\nname = "ball"\nshape = "sphere"\nposition = [0.5, -0.5, 0.0]\nradius = 0.05\n'
    path = write_toml(tmp_path, base_toml(extra=extra))
    figure = tmp_path / "plane.png"
    assert main(["study", str(path), "--preset", "tiny", "--against-local", "1", "--figure", str(figure)]) == 0
    out = capsys.readouterr().out
    for name in ("DP, without the obstacles", "| DP |", "DP + polish", "local, from the held start",
                 "local, best of the held and 1 seeded random starts"):
        assert name in out, name
    rows = [line for line in out.splitlines() if line.startswith("| DP + polish |")]
    assert len(rows) == 1 and " / " in rows[0]  # the clearance at the samples / 10x finer
    assert figure.stat().st_size > 0
    assert main(["study", str(path), "--against-local", "-1"]) == 2
