"""Results in the browser with MeshCat: live playback and standalone offline HTML.

* :func:`play` starts a local meshcat server (loopback unless asked, see
  :mod:`jdt_pin.viz.server`), draws one or two
  results side by side with their desired end-effector paths, and plays the
  motion in real time, looping, until interrupted (or ``loops`` times). The
  server process it started is ended on exit, Ctrl-C included.
* :func:`write_html` records the same scene as a meshcat ``Animation`` and
  writes ``static_html()`` — the viewer's JavaScript inlined — to a file that
  opens from ``file://`` with no network. Opening it with ``#t=0.5`` in the
  URL pauses the animation at t = 0.5 s.

Pinocchio's ``MeshcatVisualizer`` places the robot's visual geometry;
``display(q)`` is pointed at each animation frame in turn to record it.
"""

from __future__ import annotations

import base64
import logging
import re
import time
import warnings
from collections.abc import Sequence
from contextlib import contextmanager
from html import escape as html_escape
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import InternalError, ProblemError, RobotFileError
from ..files import atomic_write
from ..results.result import Result
from . import server

logger = logging.getLogger(__name__)

#: RGBA colours of the desired-path line of each result.
PATH_COLOURS = (0xD62728, 0x1F77B4, 0x2CA02C, 0x9467BD)

_SEEK_SCRIPT = """
<script>
(function () {
  function seekFromHash() {
    var m = /[#&]t=([0-9.eE+-]+)/.exec(window.location.hash);
    if (!m) { return; }
    var animator = viewer.animator;
    if (!window.jdtSceneReady || !animator || animator.actions.length === 0) { setTimeout(seekFromHash, 50); return; }
    animator.pause();
    animator.seek(parseFloat(m[1]));
  }
  window.addEventListener("load", function () { setTimeout(seekFromHash, 50); });
  window.addEventListener("hashchange", seekFromHash);
})();
</script>
"""

#: meshcat's static page fetches each command from its own data: URL and applies it when that fetch
#: resolves, so out of order; and it lists the animation (stored at the scene's root) before the
#: meshes. A mesh that replaces its placeholder after the animation bound to the placeholder never
#: moves: the robot in detached pieces, depending on load timing. This runs the commands in order,
#: the animation last, shows a loading note meanwhile, and sets ``window.jdtSceneReady`` at the end.
_ORDERED_COMMANDS = """
<div id="jdt-loading" style="position:fixed;left:12px;top:8px;font:14px sans-serif;color:#fff;
  background:rgba(0,0,0,0.55);padding:4px 8px;border-radius:4px;z-index:10">loading the scene ...</div>
<script>
(async function () {
  // each command: pieces that are base64 text or the index of a shared array (a mesh used by several robots)
  var shared = __SHARED__, commands = __COMMANDS__;
  async function bytes(text) {
    var response = await fetch("data:application/octet-binary;base64," + text);
    return new Uint8Array(await response.arrayBuffer());
  }
  for (var k = 0; k < shared.length; k++) { shared[k] = await bytes(shared[k]); }
  for (var i = 0; i < commands.length; i++) {
    var pieces = [], length = 0;
    for (var j = 0; j < commands[i].length; j++) {
      var piece = typeof commands[i][j] === "number" ? shared[commands[i][j]] : await bytes(commands[i][j]);
      pieces.push(piece);
      length += piece.length;
    }
    var command = new Uint8Array(length), at = 0;
    for (var j = 0; j < pieces.length; j++) { command.set(pieces[j], at); at += pieces[j].length; }
    viewer.handle_command_bytearray(command);
  }
  window.jdtSceneReady = true;
  document.getElementById("jdt-loading").remove();
})();
</script>
"""
#: Arrays inside meshcat commands at least this long [bytes] are embedded once, however many use them.
SHARED_ARRAY_BYTES = 4096
_COMMAND = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)\s*'
                      r"\.then\(res => res\.arrayBuffer\(\)\)\s*"
                      r"\.then\(buffer => viewer\.handle_command_bytearray\(new Uint8Array\(buffer\)\)\);")


#: How a msgpack'd meshcat command says it is an animation: its type, a 13-byte string.
_ANIMATION_TAG = b"\xadset_animation"


def _legend_html(entries: list[tuple[str, str]], notes: Sequence[tuple[str, str]] = ()) -> str:
    """A fixed legend naming each robot by its result and the colour of its desired path, then ``notes``.

    ``notes``: (text, colour) lines for what else is drawn (the closest approaches).
    """
    items = "".join(f'<div><span style="display:inline-block;width:18px;height:4px;background:{colour};'
                    f'vertical-align:middle;margin-right:6px"></span>{html_escape(label)}</div>'
                    for label, colour in (*entries, *notes))
    where = "robots side by side along +y, in this order" if len(entries) > 1 else "the desired path"
    return ('<div id="jdt-legend" style="position:fixed;left:12px;bottom:12px;font:14px sans-serif;color:#fff;'
            'background:rgba(0,0,0,0.55);padding:6px 10px;border-radius:4px;z-index:10">'
            f'{items}<div style="opacity:0.7;font-size:12px">{where}</div></div>')


def ordered_commands(html: str) -> str:
    """Meshcat's static ``html`` with its drawing commands applied in order (see :data:`_ORDERED_COMMANDS`)."""
    payloads = _COMMAND.findall(html)
    if not payloads:
        raise InternalError("meshcat's static page has no drawing commands in the expected form")
    animation = [p for p in payloads if _ANIMATION_TAG in base64.b64decode(p)[:64]]
    payloads = [p for p in payloads if p not in animation] + animation
    shared: dict[bytes, int] = {}
    recipes = [_recipe(base64.b64decode(p), shared) for p in payloads]
    stripped = _COMMAND.sub("", html)
    script = (_ORDERED_COMMANDS
              .replace("__SHARED__", "[" + ",".join(f'"{base64.b64encode(b).decode()}"' for b in shared) + "]")
              .replace("__COMMANDS__", "[" + ",".join("[" + ",".join(f'"{x}"' if isinstance(x, str) else str(x)
                                                                      for x in recipe) + "]"
                                                      for recipe in recipes) + "]"))
    return stripped.replace("</body>", script + "</body>", 1)


def _recipe(raw: bytes, shared: dict) -> list:
    """``raw`` (one msgpack'd command) as base64 pieces and indices into ``shared`` for its large arrays."""
    import umsgpack  # meshcat's own codec (meshcat depends on it)

    blobs: list[bytes] = []

    def collect(value):
        if isinstance(value, umsgpack.Ext) and len(value.data) >= SHARED_ARRAY_BYTES:
            blobs.append(value.data)
        elif isinstance(value, dict):
            for item in value.values():
                collect(item)
        elif isinstance(value, (list, tuple)):
            for item in value:
                collect(item)

    collect(umsgpack.unpackb(raw))
    pieces, at = [], 0
    for blob in blobs:
        where = raw.find(blob, at)
        if where < 0:  # not stored verbatim: keep the command whole
            return [base64.b64encode(raw).decode()]
        pieces.append(base64.b64encode(raw[at:where]).decode())
        pieces.append(shared.setdefault(blob, len(shared)))
        at = where + len(blob)
    pieces.append(base64.b64encode(raw[at:]).decode())
    return pieces


def _import_meshcat():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # pyzmq's, on import
        import meshcat
        import meshcat.animation
        import meshcat.geometry
    return meshcat


#: Mesh formats the browser is not given as files: three.js's loaders place COLLADA (up-axis and
#: scene transforms) and OBJ meshes differently from Pinocchio, which drew robots in detached pieces.
TRIANGULATED_FORMATS = (".dae", ".obj")


def visual_model(robot) -> pin.GeometryModel | None:
    """The robot's visual geometry for the browser, or None with a one-line warning.

    :meth:`~jdt_pin.Robot.visual_geometry`, with every COLLADA and OBJ mesh
    sent as the triangles Pinocchio itself loaded (coal, through assimp:
    scale and file transforms applied), so the browser shows each link where
    Pinocchio places it. STL files are sent as they are. DAE colours and
    textures are lost: the URDF's material colour is used.
    """
    try:
        geom = robot.visual_geometry()
    except RobotFileError as exc:
        warnings.warn(f"{exc}; drawing a sphere at every joint instead", stacklevel=2)
        return None
    for obj in geom.geometryObjects:
        if Path(obj.meshPath).suffix.lower() in TRIANGULATED_FORMATS and hasattr(obj.geometry, "num_vertices"):
            obj.meshPath = ""  # Pinocchio's MeshcatVisualizer then sends the loaded triangles
            obj.meshScale = np.ones(3)  # already applied to the triangles
    return geom


class _Scene:
    """One or two results drawn side by side in a meshcat visualizer."""

    def __init__(self, vis, results: Sequence[Result], labels: Sequence[str]):
        meshcat = _import_meshcat()
        from pinocchio.visualize import MeshcatVisualizer

        self.vis = vis
        self.results = list(results)
        self.labels = list(labels)
        self.drawers = []
        self.notes: list[tuple[str, str]] = []  # (text, colour) legend lines below the robots'
        robots = [r.robot for r in results]
        geoms = [visual_model(robot) for robot in robots]
        # Side by side along world y, each robot's whole swept volume (meshes included) clear of the next;
        # then the whole scene moved so that the centre of the desired paths is the world origin: meshcat's
        # camera orbits (and looks at) the origin, so the paths are what it frames.
        boxes = [_swept_box(robot, geom, res) for robot, geom, res in zip(robots, geoms, results)]
        gap = 0.15 * max(float(np.max(hi - lo)) for lo, hi in boxes)
        shifts, y = [], 0.0
        for k, box in enumerate(boxes):
            if k:
                y += boxes[k - 1][1][1] - box[0][1] + gap  # the previous robot's +y side to this one's -y side
            shifts.append(np.array([0.0, y, 0.0]))
        paths = [_desired_path(robot, res) + shift for robot, res, shift in zip(robots, results, shifts)]
        cloud = np.concatenate(paths)
        centre = 0.5 * (cloud.min(axis=0) + cloud.max(axis=0))
        lo = np.min([b[0] + s for b, s in zip(boxes, shifts)], axis=0)
        hi = np.max([b[1] + s for b, s in zip(boxes, shifts)], axis=0)
        self.box = (lo - centre, hi - centre)  # the whole scene, as placed [m]
        self.paths = [path - centre for path in paths]  # the desired paths, as placed [m]
        self.extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
        for k, node in enumerate(_node_names(labels)):
            robot, geom = robots[k], geoms[k]
            offset = shifts[k] - centre
            root = f"jdt/{node}"
            drawer = None
            if geom is not None:
                drawer = MeshcatVisualizer(robot.model, geom, geom)
                drawer.initViewer(viewer=vis)
                drawer.loadViewerModel(rootNodeName=root)
                drawer.displayCollisions(False)
            else:  # what can be drawn without meshes: a sphere at every joint and at the end effector
                for j in range(robot.model.njoints + 1):
                    vis[f"{root}/joints/{j}"].set_object(
                        meshcat.geometry.Sphere(0.035 if j < robot.model.njoints else 0.025),
                        meshcat.geometry.MeshLambertMaterial(color=0xE07020 if j < robot.model.njoints else 0x30A030),
                    )
            vis[root].set_transform(_translation(offset))
            line = meshcat.geometry.Line(
                meshcat.geometry.PointsGeometry(self.paths[k].T.astype(np.float64)),
                meshcat.geometry.LineBasicMaterial(color=PATH_COLOURS[k % len(PATH_COLOURS)], linewidth=3),
            )
            vis[f"jdt/path_{node}"].set_object(line)
            _draw_obstacles(vis, f"jdt/obstacles_{node}", results[k].meta.obstacles, offset)
            note = _draw_closest(vis, f"jdt/closest_{node}", results[k].meta.clearance, offset, self.extent)
            if note is not None:
                self.notes.append((f"{labels[k]}: {note}", f"#{CLOSEST_COLOUR:06x}"))
            self.drawers.append((drawer, robot, root, offset))
        for floor in ("/Grid", "/Axes"):  # the floor and world axes under the robots' bases, not at the paths
            vis[floor].set_property("position", [float(-c) for c in centre])  # keeps the grid's own turn
        self._camera()

    def _camera(self):
        """Frame the desired paths: looking straight down for planar tasks, obliquely otherwise.

        The camera orbits the world origin, which is the paths' centre (see
        above), from the distance :func:`camera_position` gives. meshcat's
        camera frame is y-up: positions are (x, z, -y) in world terms.
        """
        planar = all(r.meta.task is not None and r.meta.task.kind == "planar" for r in self.results)
        self.vis["/Cameras/default"].set_transform(np.eye(4))
        self.camera_position = camera_position(np.concatenate(self.paths), self.box, planar)
        x, y, z = self.camera_position
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [float(x), float(z), float(-y)])

    def legend(self) -> list[tuple[str, str]]:
        """(label, colour as #rrggbb) of each result's desired path, in the order the robots stand along +y."""
        return [(label, f"#{PATH_COLOURS[k % len(PATH_COLOURS)]:06x}") for k, label in enumerate(self.labels)]

    def duration(self) -> float:
        return max(float(r.t[-1]) for r in self.results)

    def show(self, t: float, viewer=None) -> None:
        """Place every robot at time ``t`` [s] (on ``viewer``, default the live visualizer)."""
        for res, (drawer, robot, root, _offset) in zip(self.results, self.drawers):
            k = int(np.clip(np.searchsorted(res.t, t), 0, len(res.t) - 1))
            if drawer is None:
                target = self.vis if viewer is None else viewer
                for j, point in enumerate(robot.joint_points(res.q[k])[0]):
                    target[f"{root}/joints/{j}"].set_transform(_translation(point))
                continue
            if viewer is not None:
                drawer.viewer = viewer
            drawer.display(res.q[k])
            drawer.viewer = self.vis


#: Colour and opacity of the obstacles drawn.
OBSTACLE_COLOUR, OBSTACLE_OPACITY = 0x8C564B, 0.55


def _draw_obstacles(vis, node: str, spec: dict | None, offset: np.ndarray) -> None:
    """Draw the obstacles of a result's ``meta.obstacles`` under ``node``, moved by the robot's ``offset`` [m]."""
    if not spec or not spec.get("obstacles"):
        return
    meshcat = _import_meshcat()
    from ..model.clearance import Obstacle

    material = meshcat.geometry.MeshLambertMaterial(color=OBSTACLE_COLOUR, opacity=OBSTACLE_OPACITY,
                                                    transparent=True)
    for data in spec["obstacles"]:
        try:
            parts = Obstacle.from_dict(data).parts()
        except ProblemError as exc:  # a mesh or cell file not on this machine
            warnings.warn(f"{exc}; the obstacle is not drawn", stacklevel=2)
            continue
        for name, placement, shape in parts:
            geometry, turn = _meshcat_shape(meshcat, shape)
            if geometry is None:
                warnings.warn(f"obstacle part {name!r}: a {type(shape).__name__} is not drawn", stacklevel=2)
                continue
            world = np.eye(4)
            world[:3, :3], world[:3, 3] = placement.rotation, placement.translation + offset
            vis[f"{node}/{name}"].set_object(geometry, material)
            vis[f"{node}/{name}"].set_transform(world @ turn)


#: Colour of the closest approach's mark; its points' radius as a share of the scene's extent.
CLOSEST_COLOUR, CLOSEST_POINT_SHARE = 0xFF00FF, 0.01


def _draw_closest(vis, node: str, report, offset: np.ndarray, extent: float) -> str | None:
    """Mark a result's closest approach (``meta.clearance``) under ``node``: its two points and the segment between.

    The points are where the pair named is closest, at the time named (the
    finer time grid's where :func:`~jdt_pin.analysis.annotate` computed it),
    moved by the robot's ``offset`` [m]. Returns the legend's text, or None
    when the result has no clearance report (or one without points).
    """
    if report is None:
        return None
    slack, distance, time, pair, points = report.closest()
    if points is None:
        return None
    meshcat = _import_meshcat()
    ends = np.asarray(points, dtype=float) + offset
    # drawn through whatever stands in front (the link's own surface holds one of the points)
    material = meshcat.geometry.MeshBasicMaterial(color=CLOSEST_COLOUR, depthTest=False)
    radius = max(CLOSEST_POINT_SHARE * extent, 1e-3)
    for name, point in zip(("link", "other"), ends):
        vis[f"{node}/{name}"].set_object(meshcat.geometry.Sphere(radius), material)
        vis[f"{node}/{name}"].set_transform(_translation(point))
    vis[f"{node}/segment"].set_object(meshcat.geometry.Line(
        meshcat.geometry.PointsGeometry(ends.T.copy()),
        meshcat.geometry.LineBasicMaterial(color=CLOSEST_COLOUR, linewidth=3, depthTest=False)))
    within = "inside" if slack < 0 else "outside"
    return (f"closest approach {distance * 1e3:.1f} mm ({abs(slack) * 1e3:.1f} mm {within} the margin), "
            f"{pair}, at t = {time:.3g} s")


def _meshcat_shape(meshcat, shape):
    """The meshcat geometry of a coal shape, and the turn (4, 4) from meshcat's frame to coal's (None if unknown).

    meshcat's cylinders stand along their local y, coal's along z; a capsule is
    drawn as the cylinder spanning its caps.
    """
    import coal

    turn = np.eye(4)
    if isinstance(shape, coal.Sphere):
        return meshcat.geometry.Sphere(shape.radius), turn
    if isinstance(shape, coal.Box):
        return meshcat.geometry.Box(list(2.0 * np.asarray(shape.halfSide))), turn
    if isinstance(shape, (coal.Cylinder, coal.Capsule)):
        height = 2.0 * shape.halfLength + (2.0 * shape.radius if isinstance(shape, coal.Capsule) else 0.0)
        turn[:3, :3] = pin.rpy.rpyToMatrix(np.pi / 2, 0.0, 0.0)
        return meshcat.geometry.Cylinder(height, shape.radius), turn
    if hasattr(shape, "num_tris"):  # a triangle mesh (BVH model)
        faces = np.array([[t[0], t[1], t[2]] for t in (shape.tri_indices(i) for i in range(shape.num_tris))],
                         dtype=np.uint32)
        return meshcat.geometry.TriangularMeshGeometry(np.asarray(shape.vertices(), dtype=np.float64), faces), turn
    return None, turn


#: meshcat's perspective camera: vertical field of view [deg].
CAMERA_FOV_DEG = 75.0
#: Share of the vertical field of view the framed sphere fills.
FRAMED_FRACTION = 0.8
#: Share of the scene's reach (from the paths' centre to its farthest corner) that is framed at least, so
#: that short paths do not crop the robots away.
SCENE_SHARE = 0.6


def camera_position(paths: np.ndarray, box: tuple[np.ndarray, np.ndarray], planar: bool) -> np.ndarray:
    """World position [m] of a camera that looks at the origin and frames the points ``paths`` (N, 3) around it.

    The framed sphere's radius is the paths' farthest point or
    :data:`SCENE_SHARE` of the farthest corner of the scene's box ``box``
    (lo, hi), whichever is larger; it fills :data:`FRAMED_FRACTION` of the
    vertical field of view.

    Planar tasks are seen from straight above (+z; world x to the right and
    y up on the screen), others from the (+x, -y) side, 25 degrees above the
    horizon, so that robots standing side by side along +y do not hide
    each other.
    """
    reach = float(np.linalg.norm(np.maximum(np.abs(box[0]), np.abs(box[1]))))  # the farthest corner
    radius = max(float(np.max(np.linalg.norm(paths, axis=1))), SCENE_SHARE * reach)
    distance = radius / np.sin(np.radians(0.5 * FRAMED_FRACTION * CAMERA_FOV_DEG))
    if planar:
        direction = np.array([0.0, -0.01, 1.0])  # a hair south of the vertical: +y is up on the screen
    else:
        elevation, azimuth = np.radians(25.0), np.radians(-45.0)
        direction = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                              np.sin(elevation)])
    return distance * direction / np.linalg.norm(direction)


def _desired_path(robot, result: Result) -> np.ndarray:
    """The result's desired end-effector path in the robot's world frame [m], (N, 3); planar paths at the hand's z."""
    x = np.asarray(result.x_des, dtype=np.float64)
    if x.shape[1] >= 3:
        return x[:, :3].copy()
    ee_z = float(robot.joint_points(result.q[:1])[0, -1, 2])
    return np.column_stack([x[:, :2], np.full(len(x), ee_z)])


def _swept_box(robot, geom, result: Result, samples: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """World box [m] (lo, hi) that the robot fills over the motion: its mesh vertices, or its joints without meshes."""
    qs = result.q[np.unique(np.linspace(0, len(result.q) - 1, samples).astype(int))]
    points = [robot.joint_points(qs).reshape(-1, 3)]
    if geom is not None:
        data, gdata = robot.model.createData(), geom.createData()
        vertices = [np.asarray(obj.geometry.vertices())[::20] if hasattr(obj.geometry, "vertices") else None
                    for obj in geom.geometryObjects]
        for q in qs:
            pin.forwardKinematics(robot.model, data, robot.configuration(q))
            pin.updateGeometryPlacements(robot.model, data, geom, gdata)
            for i, v in enumerate(vertices):
                if v is not None and len(v):
                    M = gdata.oMg[i]
                    points.append(v @ M.rotation.T + M.translation)
    cloud = np.concatenate(points)
    return cloud.min(axis=0), cloud.max(axis=0)


def _translation(offset) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = np.asarray(offset, dtype=np.float64)
    return T


def _labels(results: Sequence[Result], labels: Sequence[str] | None) -> list[str]:
    """The legend's text per robot: ``labels``, or the result's problem and criterion (``planar3 · disturbance``)."""
    if labels:
        return list(labels)
    out = []
    for r in results:
        name = " · ".join(part for part in (r.meta.problem, r.meta.criterion.name if r.meta.criterion else "")
                          if part) or "result"
        while name in out:
            name += " (2)"
        out.append(name)
    return out


def _node_names(labels: Sequence[str]) -> list[str]:
    """Scene-tree names for the labels (meshcat paths: no ``/``, spaces or punctuation), unique."""
    out = []
    for label in labels:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", label).strip("_") or "robot"
        while name in out:
            name += "_2"
        out.append(name)
    return out


@contextmanager
def meshcat_server(host: str = "127.0.0.1"):
    """A meshcat visualizer on a server started here (see :mod:`jdt_pin.viz.server`), ended on exit."""
    import contextlib
    import io

    meshcat = _import_meshcat()
    running = server.start(host)
    proc = running.process
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL; callers report it
            vis = meshcat.Visualizer(zmq_url=running.zmq_url)
        yield vis, proc
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def write_html(results: Sequence[Result], path: str | Path, labels: Sequence[str] | None = None,
               fps: float = 30.0) -> Path:
    """Write a standalone offline HTML animation of ``results`` (one or two); returns its path."""
    meshcat = _import_meshcat()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with meshcat_server() as (vis, _):
        scene = _Scene(vis, results, _labels(results, labels))
        anim = meshcat.animation.Animation(default_framerate=fps)
        n_frames = int(np.ceil(scene.duration() * fps)) + 1
        for frame_index in range(n_frames):
            with anim.at_frame(vis, frame_index) as frame:
                scene.show(frame_index / fps, viewer=frame)
        vis.set_animation(anim, play=True, repetitions=1000)
        html = vis.static_html()
        legend = _legend_html(scene.legend(), scene.notes)
    html = ordered_commands(html).replace("</body>", legend + _SEEK_SCRIPT + "</body>", 1)
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(html)
    return path


def play(results: Sequence[Result], labels: Sequence[str] | None = None, loops: int | None = None,
         speed: float = 1.0, on_ready=None, host: str = "127.0.0.1") -> None:
    """Play ``results`` live in the browser, looping (``loops`` times, or until Ctrl-C).

    ``on_ready(url, server_pid, legend, notes)`` is called once the scene is
    drawn (``legend``: :meth:`_Scene.legend`, (label, path colour) per robot;
    ``notes``: (text, colour) of what else is marked, the closest approaches). The
    server listens on ``host`` only (the loopback interface by default; e.g.
    ``"0.0.0.0"`` to show the viewer to other machines).
    """
    with meshcat_server(host) as (vis, proc):
        scene = _Scene(vis, results, _labels(results, labels))
        scene.show(0.0)
        if on_ready is not None:
            on_ready(vis.url(), None if proc is None else proc.pid, scene.legend(), scene.notes)
        duration = scene.duration()
        frame_dt = 1.0 / 30.0
        count = 0
        try:
            while loops is None or count < loops:
                start = time.perf_counter()
                while True:
                    t = (time.perf_counter() - start) * speed
                    if t > duration:
                        break
                    scene.show(t)
                    time.sleep(frame_dt)
                scene.show(duration)
                time.sleep(0.5)
                count += 1
        except KeyboardInterrupt:
            logger.info("stopped by the user")
