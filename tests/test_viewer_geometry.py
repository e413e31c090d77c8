"""The browser shows every link where Pinocchio places it: world boxes of the meshes read back from the page.

For the shipped Panda (COLLADA meshes) and a URDF with OBJ meshes, the
offline HTML is loaded in headless Chromium with a script that seeks the
animation to a time and writes the world-space bounding box of every
visual mesh into the page; each is compared with the box of the same mesh's
triangles placed by Pinocchio at that time (<= 1e-4 m).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from browser import chromium, dump_dom
from conftest import ROBOTS, write_urdf

import jdt_pin
from jdt_pin.viz import viewer

pytestmark = pytest.mark.skipif(chromium() is None, reason="needs Debian's chromium (apt-get install chromium)")

#: The end of a page script: its ``out`` object written into the page as JSON, for the test to read back.
REPORT_TAIL = """    var pre = document.createElement("pre");
    pre.id = "jdt-state";
    pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  }
  window.addEventListener("load", function () { setTimeout(dump, 100); });
})();
</script>
"""

STATE_SCRIPT = """
<script>
(function () {
  function dump() {
    var animator = viewer.animator;
    if (!window.jdtSceneReady || !animator || animator.actions.length === 0) { setTimeout(dump, 50); return; }
    var t = parseFloat(/[#&]t=([0-9.eE+-]+)/.exec(window.location.hash)[1]);
    animator.pause();
    animator.seek(t);
    viewer.scene.updateMatrixWorld(true);
    var THREE = MeshCat.THREE, out = {};
    var robots = viewer.scene_tree.find(["meshcat", "jdt"]).children;
    for (var label in robots) {
      var visuals = robots[label].children["visuals"];
      if (!visuals) { continue; }
      for (var name in visuals.children) {
        var box = new THREE.Box3(), v = new THREE.Vector3();
        visuals.children[name].object.traverse(function (o) {  // the vertices themselves, in world coordinates
          var position = o.geometry && o.geometry.attributes && o.geometry.attributes.position;
          if (!position) { return; }
          for (var k = 0; k < position.count; k++) {
            box.expandByPoint(v.fromBufferAttribute(position, k).applyMatrix4(o.matrixWorld));
          }
        });
        out[label + "/" + name] = [box.min.x, box.min.y, box.min.z, box.max.x, box.max.y, box.max.z];
      }
      out[label + "/"] = Array.from(robots[label].object.matrixWorld.elements);
    }
""" + REPORT_TAIL


def _page_state(html, script, name, tmp_path, fragment="") -> dict:
    """What ``script`` reports from the page ``html`` loaded in headless Chromium (URL ``fragment`` appended)."""
    page = tmp_path / f"{name}.html"
    page.write_text(html.read_text().replace("</body>", script + "</body>", 1))
    dom = dump_dom(f"file://{page}{fragment}", tmp_path / "chromium")
    match = re.search(r'<pre id="jdt-state">(.*?)</pre>', dom, re.S)
    assert match, "the page did not report its scene"
    return json.loads(match.group(1).replace("&quot;", '"'))


def _page_boxes(html, t, tmp_path) -> dict:
    return _page_state(html, STATE_SCRIPT, f"state_{t:g}", tmp_path, f"#t={t:g}")


def _pinocchio_boxes(result, t) -> dict:
    robot = result.robot
    geom = viewer.visual_model(robot)
    data, gdata = robot.model.createData(), geom.createData()
    q = result.q[int(np.clip(np.searchsorted(result.t, t), 0, len(result.t) - 1))]
    pin.forwardKinematics(robot.model, data, robot.configuration(q))
    pin.updateGeometryPlacements(robot.model, data, geom, gdata)
    boxes = {}
    for i, obj in enumerate(geom.geometryObjects):
        mesh = obj.geometry
        vertices = np.asarray(mesh.vertices())
        world = vertices @ gdata.oMg[i].rotation.T + gdata.oMg[i].translation
        boxes[obj.name] = np.concatenate([world.min(axis=0), world.max(axis=0)])
    return boxes


def _in_robot_frame(box, root) -> np.ndarray:
    """A page box (three.js world) in the robot root's frame, exactly.

    meshcat's scene is Y-up, a signed axis permutation of the robot's Z-up world: boxes map to boxes.
    """
    inverse = np.linalg.inv(root)
    corners = np.array([[x, y, z, 1.0] for x in box[0::3] for y in box[1::3] for z in box[2::3]]) @ inverse.T
    return np.concatenate([corners[:, :3].min(axis=0), corners[:, :3].max(axis=0)])


def _compare(result, label, html, tmp_path, times):
    for t in times:
        page = _page_boxes(html, t, tmp_path)
        root = np.array(page[label + "/"]).reshape(4, 4).T  # three.js matrices are column-major
        expected = _pinocchio_boxes(result, t)
        shown = {k.split("/", 1)[1]: np.array(v) for k, v in page.items()
                 if k.startswith(label + "/") and k != label + "/"}
        assert set(expected) == set(shown)
        worst = max(float(np.max(np.abs(_in_robot_frame(shown[name], root) - box))) for name, box in expected.items())
        assert worst <= 1e-4, f"t = {t}: a link is {worst:.3g} m from where Pinocchio places it"


@pytest.fixture(scope="module")
def panda_result():
    result = jdt_pin.solve(jdt_pin.load_problem(ROBOTS / "panda.toml"), "coarse", polish=False)
    assert result.ok
    return result


def test_panda_collada_meshes_are_where_pinocchio_places_them(panda_result, tmp_path):
    result = panda_result
    html = viewer.write_html([result], tmp_path / "panda.html", labels=["p1"])
    _compare(result, "p1", html, tmp_path, (0.0, 1.0, 2.0))


def test_obj_meshes_are_where_pinocchio_places_them(tmp_path):
    import example_robot_data

    meshes = Path(example_robot_data.getModelPath("laikago_description")) / "laikago_description" / "meshes"
    assert (meshes / "thigh.obj").is_file()
    inertial = ('<inertial><origin xyz="0.1 0 0"/><mass value="1.0"/>'
                '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>')
    visuals = [f'<visual><origin xyz="0.1 0 0" rpy="0.3 0 0.2"/><geometry><mesh filename="{meshes / name}" '
               f'scale="1.5 1 1"/></geometry></visual>' for name in ("thigh.obj", "calf.obj", "hip.obj")]
    urdf = write_urdf(tmp_path / "obj_arm.urdf", [("revolute", "0 0 1", "0 0 0"), ("revolute", "0 0 1", "0.5 0 0"),
                                                  ("revolute", "0 0 1", "0.4 0 0")],
                      inertials=[inertial + v for v in visuals])
    robot = jdt_pin.load_robot(urdf, "tip", gravity=False)
    q0 = robot.configuration(np.array([0.0, 0.6, 0.6]))
    start = robot.frame_placement(q0).translation[:2]
    task = jdt_pin.EndEffectorTask(robot, jdt_pin.CartesianPath.line(start, start + [-0.1, 0.1], 1.0))
    grid = {"dt": 0.1, "knot_position_step": 0.1, "knot_dt": 0.1,
            "j2": {"position": [-0.4, 1.6, 0.05], "velocity": [-2.0, 2.0, 0.2], "control": [-20.0, 20.0, 2.0]}}
    problem = jdt_pin.build_problem(task, ["j2"], q0, control_type="acceleration", grids={"g": grid})
    result = jdt_pin.solve(problem, "g")
    assert result.ok
    html = viewer.write_html([result], tmp_path / "obj.html", labels=["arm"])
    _compare(result, "arm", html, tmp_path, (0.0, 0.5, 1.0))


def test_two_robots_stand_clear_of_each_other(panda_result, tmp_path):
    result = panda_result
    html = viewer.write_html([result, result], tmp_path / "two.html", labels=["a", "b"])
    page = _page_boxes(html, 1.0, tmp_path)
    rotation = np.array(page["a/"]).reshape(4, 4).T
    rotation[:3, 3] = 0.0  # meshcat's Y-up turn only: boxes in the scene's world frame
    spans = {}
    for label in ("a", "b"):
        boxes = [_in_robot_frame(np.array(v), rotation) for k, v in page.items()
                 if k.startswith(label + "/") and k != label + "/"]
        spans[label] = (min(b[1] for b in boxes), max(b[4] for b in boxes))  # the robot's extent along y
    assert spans["a"][1] < spans["b"][0], spans  # side by side, no overlap
    one = viewer.write_html([result], tmp_path / "one.html", labels=["a"])
    assert html.stat().st_size < 1.2 * one.stat().st_size  # each mesh embedded once, however many robots use it


CAMERA_SCRIPT = """
<script>
(function () {
  function dump() {
    if (!window.jdtSceneReady) { setTimeout(dump, 50); return; }
    viewer.render();  // the orbit controls aim the camera
    viewer.scene.updateMatrixWorld(true);
    var THREE = MeshCat.THREE, out = {paths: {}};
    var root = viewer.scene_tree.find(["meshcat"]).object, nodes = viewer.scene_tree.find(["meshcat", "jdt"]).children;
    out.origin = new THREE.Vector3().applyMatrix4(root.matrixWorld).project(viewer.camera).toArray();
    for (var name in nodes) {
      if (name.indexOf("path_") !== 0) { continue; }
      var ndc = [];
      nodes[name].object.traverse(function (o) {
        var position = o.geometry && o.geometry.attributes && o.geometry.attributes.position;
        if (!position) { return; }
        for (var k = 0; k < position.count; k++) {
          ndc.push(new THREE.Vector3().fromBufferAttribute(position, k).applyMatrix4(o.matrixWorld)
                   .project(viewer.camera).toArray());
        }
      });
      out.paths[name] = ndc;
    }
""" + REPORT_TAIL


@pytest.mark.parametrize("count", [1, 2])
def test_the_camera_frames_the_desired_paths(panda_result, count, tmp_path):
    """The page's camera looks at the paths' centre (the world origin) and every path point is well inside the view."""
    html = viewer.write_html([panda_result] * count, tmp_path / "camera.html", labels=["a", "b"][:count])
    state = _page_state(html, CAMERA_SCRIPT, "camera_state", tmp_path)
    assert np.allclose(state["origin"][:2], 0.0, atol=1e-6)  # the orbit centre is the centre of the screen
    assert len(state["paths"]) == count
    for ndc in state["paths"].values():
        ndc = np.array(ndc)
        assert np.all(np.abs(ndc[:, :2]) < 0.9), "a path point is outside or at the edge of the view"
        assert np.all(np.abs(ndc[:, 2]) < 1.0)  # between the near and far planes
    every = np.concatenate([np.array(v) for v in state["paths"].values()])
    centre = 0.5 * (every.min(axis=0) + every.max(axis=0))
    assert np.all(np.abs(centre[:2]) < 0.15), centre  # the paths, not the robots' bases, are in the middle


def test_camera_distance_frames_the_paths_and_a_share_of_the_scene():
    paths = np.array([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    small = (np.array([-0.4, -0.1, -0.1]), np.array([0.4, 0.1, 0.1]))
    large = (np.array([-3.0, -0.1, -0.1]), np.array([0.4, 0.1, 0.1]))
    half_angle = np.radians(0.5 * viewer.FRAMED_FRACTION * viewer.CAMERA_FOV_DEG)
    for planar in (True, False):
        near = viewer.camera_position(paths, small, planar)
        assert np.isclose(np.linalg.norm(near), 0.3 / np.sin(half_angle))  # the paths set the distance
        far = viewer.camera_position(paths, large, planar)
        reach = np.linalg.norm([3.0, 0.1, 0.1])
        assert np.isclose(np.linalg.norm(far), viewer.SCENE_SHARE * reach / np.sin(half_angle))
    assert viewer.camera_position(paths, small, True)[2] > 0.99 * np.linalg.norm(near)  # planar: from above
